"""Local pretrained weights: read a state-dict file and load what fits. Nothing is downloaded."""

from __future__ import annotations

import re
from pathlib import Path

import torch
from torch import nn


def read_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """A state dict from a `.safetensors` file or a weights-only torch file (never unpickled)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pretrained weights {str(path)!r}: no such file")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file
        return load_file(str(path))
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ValueError(f"pretrained weights {str(path)!r}: not a readable state dict ({exc})") from exc
    if not isinstance(state, dict):
        raise ValueError(f"pretrained weights {str(path)!r}: holds a {type(state).__name__}, not a state dict")
    return state.get("state_dict", state)


_DOMAIN_KEY = re.compile(r"\.norms\.[^.]+\.")


def load_matching(module: nn.Module, state: dict[str, torch.Tensor], source: str) -> int:
    """Copy every tensor of `state` whose name and shape match into `module`; return the count.

    A domain-adaptive norm (`...norms.<domain>.weight`) takes the plain norm's tensor
    (`....weight`) for every domain. Raises when nothing matches, since that means the file is for another network.
    """
    own = module.state_dict()
    loaded = 0
    for name, target in own.items():
        tensor = state.get(name, state.get(_DOMAIN_KEY.sub(".", name)))
        if tensor is None:
            continue
        if tensor.shape == target.shape:
            own[name] = tensor.to(target.dtype)
            loaded += 1
    if loaded == 0:
        raise ValueError(f"pretrained weights {source!r}: no tensor matches {type(module).__name__}")
    module.load_state_dict(own)
    return loaded
