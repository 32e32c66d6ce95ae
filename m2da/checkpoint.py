"""Checkpoints: one safetensors file, the model config as JSON in its metadata. Never pickle.

    save("ckpt.safetensors", model, extra={"epoch": "3"})
    model, cfg = load("ckpt.safetensors")                 # rebuilds the model from its config
    model, cfg = load("ckpt.safetensors", expect=my_cfg)  # refuses a checkpoint of another config
    save("ship.safetensors", model, weights="int8")      # a quarter of the size, for shipping
    reconfigure("ship.safetensors", "tuned.safetensors", "controller.light_stop_distance=6.5")

With weights="int8", every weight matrix and convolution kernel is stored as int8 with one
fp32 scale per output channel (symmetric, scale = max |w| / 127) and dequantized to fp32 by
`load`; biases, norms and buffers stay fp32. The bf16 inference path sees a difference of the
same order as bf16 rounding itself (measured per checkpoint, see the model card).

The controller and tracker run after the network and are not trained, yet a service runs the
ones its checkpoint stores: `reconfigure` writes a copy with some of their settings changed,
the same tensors under a new digest, and says in RECONFIGURED_KEY what it changed from what.
"""

from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from .config import CONFIG_KEY, ConfigError, M2DAConfig, apply_settings, config_differences
from .model import M2DA, build

STORAGE_KEY = "m2da_weights"
RECONFIGURED_KEY = "reconfigured"  # JSON list of {"from": digest, "settings": [...]}, oldest first
RUNTIME_SECTIONS = ("tracker", "controller")  # config sections the weights do not depend on
STORAGES = ("fp32", "int8")
SCALE_SUFFIX = ".int8_scale"
QUANTIZE_MIN_NUMEL = 4096  # smaller tensors gain nothing from int8


class CheckpointError(ValueError):
    """A checkpoint is unreadable or does not fit; the message says why."""


def save(path: str | Path, model: M2DA, extra: dict[str, str] | None = None, weights: str = "fp32") -> Path:
    """Write the model's weights and config; `extra` metadata must be str -> str; weights:
    "fp32" or "int8" (per-channel, see the module docstring)."""
    if weights not in STORAGES:
        raise CheckpointError(f"weights={weights!r}: expected one of {STORAGES}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {CONFIG_KEY: json.dumps(model.cfg.to_dict(), sort_keys=True), STORAGE_KEY: weights}
    for key, value in (extra or {}).items():
        if not isinstance(key, str) or not isinstance(value, str) or key in (CONFIG_KEY, STORAGE_KEY):
            raise CheckpointError(f"checkpoint metadata {key!r}={value!r}: expected str -> str, not "
                                  f"{CONFIG_KEY!r} or {STORAGE_KEY!r}")
        meta[key] = value
    tensors = {k: v.detach().float().contiguous().cpu() if v.is_floating_point() else v.detach().contiguous().cpu()
               for k, v in model.state_dict().items()}
    if weights == "int8":
        tensors = quantize(tensors)
    _write(tensors, path, meta)
    return path


def _write(tensors: dict[str, torch.Tensor], path: Path, meta: dict[str, str]) -> None:
    """save_file through a temporary file, then its JSON header rewritten with sorted keys:
    safetensors writes the header in hash order, which changes from process to process, and
    the file's digest names the weights and settings a service runs (`digest`)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_file(tensors, str(tmp), metadata=meta)
    with open(tmp, "r+b") as f:
        (size,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(size))
        canonical = json.dumps(header, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()
        if len(canonical) > size:
            raise CheckpointError(f"{str(path)!r}: the sorted header is {len(canonical)} bytes, the written {size}")
        f.seek(8)
        f.write(canonical.ljust(size, b" "))  # safetensors pads its header with spaces too
    tmp.replace(path)


def quantize(tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Weight tensors (2+ dims, >= QUANTIZE_MIN_NUMEL) to int8 plus a per-output-channel scale."""
    out = {}
    for name, t in tensors.items():
        if t.is_floating_point() and t.dim() >= 2 and t.numel() >= QUANTIZE_MIN_NUMEL:
            scale = t.abs().amax(dim=tuple(range(1, t.dim())), keepdim=True).clamp_min(1e-12) / 127.0
            out[name] = torch.round(t / scale).clamp(-127, 127).to(torch.int8)
            out[name + SCALE_SUFFIX] = scale.float()
        else:
            out[name] = t
    return out


def dequantize(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The inverse of `quantize` (up to rounding): fp32 tensors under their own names."""
    out = {}
    for name, t in state.items():
        if name.endswith(SCALE_SUFFIX):
            continue
        scale = state.get(name + SCALE_SUFFIX)
        out[name] = t.float() * scale if scale is not None else t
    return out


def read_metadata(path: str | Path) -> dict[str, str]:
    """The checkpoint's metadata (config JSON included) without loading the weights."""
    from safetensors import safe_open
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r}: no such file")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {str(path)!r}: not a safetensors file ({exc})") from exc
    if CONFIG_KEY not in meta:
        raise CheckpointError(f"checkpoint {str(path)!r}: no {CONFIG_KEY!r} in its metadata")
    return meta


def read_config(path: str | Path) -> M2DAConfig:
    meta = read_metadata(path)
    try:
        return M2DAConfig.from_dict(json.loads(meta[CONFIG_KEY]))
    except (json.JSONDecodeError, ConfigError) as exc:
        raise CheckpointError(f"checkpoint {str(path)!r}: bad config ({exc})") from exc


def digest(path: str | Path) -> str:
    """sha256 of the file, hex: names the exact weights a service runs."""
    with open(path, "rb") as f:  # sim_client.evaluate computes the same without importing torch
        return hashlib.file_digest(f, "sha256").hexdigest()


def load(path: str | Path, expect: M2DAConfig | None = None) -> tuple[M2DA, M2DAConfig]:
    """Rebuild the model from the checkpoint's config and load its weights.

    With `expect`, any differing field (local pretrained-weight paths aside) raises,
    naming each difference.
    """
    cfg = read_config(path)
    if expect is not None:
        ignore = ("camera_weights", "lidar_weights", "attention_weights")
        got = cfg.to_dict()
        want = expect.to_dict()
        for d in (got, want):
            d["backbone"] = {k: v for k, v in d["backbone"].items() if k not in ignore}
        diffs = config_differences(got, want, ("checkpoint", "expected"))
        if diffs:
            raise CheckpointError(f"checkpoint {str(path)!r} does not match the expected config: "
                                  + "; ".join(diffs))
    model = build(cfg.replace(backbone={"camera_weights": None, "lidar_weights": None,
                                        "attention_weights": None}))
    storage = read_metadata(path).get(STORAGE_KEY, "fp32")
    if storage not in STORAGES:
        raise CheckpointError(f"checkpoint {str(path)!r}: weights stored as {storage!r}, expected one of {STORAGES}")
    try:
        state = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {str(path)!r}: unreadable weights ({exc})") from exc
    if storage == "int8":
        state = dequantize(state)
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    wrong = sorted(k for k in set(own) & set(state) if own[k].shape != state[k].shape)
    if missing or unexpected or wrong:
        raise CheckpointError(f"checkpoint {str(path)!r} does not fit its config: missing {missing[:5]}, "
                              f"unexpected {unexpected[:5]}, wrong shape {wrong[:5]}")
    model.load_state_dict(state)
    return model, cfg


def reconfigure(path: str | Path, out: str | Path, *settings: str) -> Path:
    """Write checkpoint `path` to `out` (which may be `path`) with `settings`
    ('controller.light_stop_distance=6.5', see `config.override`) of RUNTIME_SECTIONS changed
    in its stored config: the same tensors and other metadata, and RECONFIGURED_KEY extended
    by this change. Fields the stored config lacks (added to the code after it was written)
    stay absent unless set, so they keep today's defaults."""
    if not settings:
        raise CheckpointError("reconfigure: no settings given")
    meta = read_metadata(path)
    stored = json.loads(meta[CONFIG_KEY])
    known = read_config(path).to_dict()
    for setting in settings:
        section = setting.partition(".")[0].strip()
        if section not in RUNTIME_SECTIONS:
            raise CheckpointError(f"setting {setting!r}: only {list(RUNTIME_SECTIONS)} can change without "
                                  f"retraining, not {section!r}")
    try:
        M2DAConfig.from_dict(apply_settings(stored, settings, known))
    except ConfigError as exc:
        raise CheckpointError(f"checkpoint {str(path)!r}: {exc}") from exc
    history = json.loads(meta.get(RECONFIGURED_KEY, "[]"))
    history.append({"from": digest(path), "settings": list(settings)})
    meta = {**meta, CONFIG_KEY: json.dumps(stored, sort_keys=True), RECONFIGURED_KEY: json.dumps(history)}
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {str(path)!r}: unreadable weights ({exc})") from exc
    out = Path(out)
    try:
        _write(tensors, out, meta)
    except (SafetensorError, OSError) as exc:
        raise CheckpointError(f"cannot write {str(out)!r}: {exc}") from exc
    return out
