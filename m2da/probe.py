"""Does a model look at its inputs? How much its features and outputs vary over the frames
of one drive.

    python -m m2da.probe runs/lite_drive/last.safetensors --data data/c1 data/c2

Frames are taken 8 at a time from single episodes (one weather, one daylight), so what
varies between them is the scene: the road ahead, the agents, the lights. For the encoder's
memory and each part of the decoder's output (waypoint, perception and traffic queries),
`relative spread` is the standard deviation over an episode's frames, averaged over tokens
and channels, divided by the standard deviation over everything: about 0.1-0.2 in an
untrained model, 0 when the part no longer depends on the scene. For the outputs it is the
plain standard deviation over the frames (occupancy and traffic probabilities, waypoints in
m). Each figure is the median over episodes. A model whose decoder spread is near 0 drives
from the target point alone: its object map and traffic heads answer the same for every
frame. Across episodes such a model may still vary (night against day), which is why the
spread is taken within them. The first shipped `lite` (post-norm, 1,100 steps) had a decoder
spread of 0.0004; the pre-norm one that replaced it (760 steps) 0.19.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from . import checkpoint
from .dataset import ShardDataset
from .model import M2DA
from .training import split_shards

COLLAPSED = 0.01  # relative decoder spread below which the heads see (almost) nothing of the input


def relative_spread(x: torch.Tensor) -> float:
    """x: (frames, ...) -> std over frames (mean over the rest) / std over all of x."""
    return float(x.std(0).mean() / (x.std() + 1e-12))


def input_sensitivity(model: M2DA, batches: list[tuple[dict, dict]]) -> dict[str, float]:
    """The spreads over the frames of each batch (dicts of inputs, as `ShardDataset` makes
    them; a batch should be frames of one episode), the median over batches."""
    per_batch = [_spreads(model, inputs) for inputs, _ in batches]
    result = {k: float(np.median([s[k] for s in per_batch])) for k in per_batch[0]}
    return {**result, "episodes": len(per_batch), "frames": sum(len(b[0]["target_point"]) for b in batches)}


def _spreads(model: M2DA, inputs: dict) -> dict[str, float]:
    if len(inputs["target_point"]) < 2:
        raise ValueError(f"a batch of {len(inputs['target_point'])} frame(s): the spread needs at least 2")
    parts: dict[str, torch.Tensor] = {}

    def keep(name):
        def hook(_, __, out):
            names = (name,) if isinstance(out, torch.Tensor) else (f"{name}_waypoint", f"{name}_perception",
                                                                     f"{name}_traffic")
            parts.update(zip(names, (out,) if isinstance(out, torch.Tensor) else out))
        return hook

    handles = [model.encoder.register_forward_hook(keep("encoder")),
               model.decoder.register_forward_hook(keep("decoder"))]
    model.eval()
    try:
        with torch.no_grad():
            out = model(inputs)
    finally:
        for h in handles:
            h.remove()
    result = {f"{k}_relative_spread": relative_spread(v.float()) for k, v in parts.items()}
    result.update(occupancy_std=float(out["objects"][..., 0].sigmoid().std(0).mean()),
                  traffic_std=float(out["traffic"].sigmoid().std(0).mean()),
                  waypoints_std_m=float(out["waypoints"].std(0).mean()))
    return result


def collapsed(sensitivity: dict[str, float]) -> bool:
    """Whether the decoder's outputs no longer depend on the frame."""
    return max(sensitivity[f"decoder_{p}_relative_spread"] for p in ("waypoint", "perception", "traffic")) < COLLAPSED


def spread(n: int, k: int) -> np.ndarray:
    """At most k indices of range(n), evenly spread, first and last included."""
    return np.unique(np.linspace(0, n - 1, min(k, n)).astype(int))


def episode_batches(paths: list[Path], cfg, episodes: int = 4, per_episode: int = 8) -> list[tuple[dict, dict]]:
    """One batch of `per_episode` frames, evenly spread, from each of `episodes` shards
    (one shard is one episode) evenly spread over `paths`."""
    if not paths:
        raise ValueError("no shards to take frames from")
    batches = []
    for s in spread(len(paths), episodes):
        data = ShardDataset([paths[s]], cfg)
        picks = spread(len(data), per_episode)
        items = [data[int(i)] for i in picks]
        batches.append(tuple({k: torch.stack([it[j][k] for it in items]) for k in items[0][j]} for j in (0, 1)))
    return batches


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m m2da.probe", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--data", type=Path, nargs="+", required=True, help="collect folders")
    parser.add_argument("--val-towns", type=int, nargs="*", default=[], help="default: the data's last town")
    parser.add_argument("--episodes", type=int, default=8)
    args = parser.parse_args(argv)
    try:
        model, cfg = checkpoint.load(args.checkpoint)
        _, held, _ = split_shards(tuple(args.data), tuple(args.val_towns))
        result = input_sensitivity(model, episode_batches(held, cfg, args.episodes))
    except (ValueError, OSError, checkpoint.CheckpointError) as exc:
        print(f"m2da.probe: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({**result, "collapsed": collapsed(result)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
