"""Driving data shards (numpy only): one compressed .npz per expert episode.

Arrays of a shard with F frames (images at half resolution, 300 x 400, RGB):

    left, front, right   (F, 300, 400, 3) uint8
    lidar_points         (P, 4) float16, the frames' points one after another (ego frame)
    lidar_offsets        (F + 1,) int64: frame i owns lidar_points[off[i]:off[i+1]]
    stamp (F,) int64 ns; speed (F,) float32 m/s; target_point (F, 2) float32 m ego frame
    command (F,) int8 (index into COMMANDS); pose (F, 3) float32 world x, y, yaw
    waypoints (F, W, 2) float32: the expert's future positions, 0.5 s apart, ego frame
    object_map (F, G, G, 7) float16: the object-map target (m2da.objects layout)
    traffic (F, 3) uint8: stopping for a red (or yellow) light, stopping at a stop sign, in a
                         junction (the expert's own reason to brake now, not "a light is ahead")
    attention (F, 150, 200) uint8: the attention target over the full front image (255 = max)
    meta: a JSON string (town seed, route, weather, daylight, density, scenarios, version)

Half-resolution images keep every crop the presets take (the paper's 224 crop comes from a
262-pixel region at this scale).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .controller import STANDING

COMMANDS = ("follow", "left", "right", "straight", "change_left", "change_right")
IMAGE_SHAPE = (300, 400, 3)
ATTENTION_SHAPE = (150, 200)
FORMAT_VERSION = 1
FIELDS = ("left", "front", "right", "lidar_points", "lidar_offsets", "stamp", "speed", "target_point", "command",
          "pose", "waypoints", "object_map", "traffic", "attention", "meta")


class DataError(ValueError):
    """A data file (shard, video, image) is missing, corrupt or not in its layout; the message says which."""


def write_shard(path: str | Path, frames: list[dict], meta: dict) -> Path:
    """Write frames (dicts with the per-frame fields above; 'lidar' as (N, 4) points) to
    `path` atomically (a partial file never has the final name)."""
    if not frames:
        raise DataError(f"shard {str(path)!r}: no frames to write")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    counts = [len(f["lidar"]) for f in frames]
    arrays = {name: np.stack([f[name] for f in frames]) for name in
              ("left", "front", "right", "stamp", "speed", "target_point", "command", "pose", "waypoints",
               "object_map", "traffic", "attention")}
    for name, shape in (("left", IMAGE_SHAPE), ("front", IMAGE_SHAPE), ("right", IMAGE_SHAPE),
                        ("attention", ATTENTION_SHAPE)):
        if arrays[name].shape[1:] != shape:
            raise DataError(f"shard {str(path)!r}: {name} of shape {arrays[name].shape[1:]}, expected {shape}")
    arrays.update(
        left=arrays["left"].astype(np.uint8), front=arrays["front"].astype(np.uint8),
        right=arrays["right"].astype(np.uint8), stamp=arrays["stamp"].astype(np.int64),
        speed=arrays["speed"].astype(np.float32), target_point=arrays["target_point"].astype(np.float32),
        command=arrays["command"].astype(np.int8), pose=arrays["pose"].astype(np.float32),
        waypoints=arrays["waypoints"].astype(np.float32), object_map=arrays["object_map"].astype(np.float16),
        traffic=arrays["traffic"].astype(np.uint8), attention=arrays["attention"].astype(np.uint8),
        lidar_points=np.concatenate([np.asarray(f["lidar"], np.float32).reshape(-1, 4) for f in frames])
        .astype(np.float16),
        lidar_offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        meta=np.array(json.dumps({**meta, "format": FORMAT_VERSION})))
    return _save(path, arrays)


def replace_field(path: str | Path, name: str, values: np.ndarray) -> Path:
    """Rewrite one per-frame field of a shard (same length and shape, cast to its dtype),
    atomically; every other array is kept as it is."""
    path = Path(path)
    if name not in FIELDS or name in ("lidar_points", "lidar_offsets", "meta"):
        raise DataError(f"shard {str(path)!r}: {name!r} is not a per-frame field")
    arrays = read_shard(path)
    old = arrays[name]
    if np.shape(values) != old.shape:
        raise DataError(f"shard {str(path)!r}: {name} has shape {old.shape}, the new values {np.shape(values)}")
    arrays[name] = np.asarray(values).astype(old.dtype)
    arrays["meta"] = np.array(json.dumps(arrays["meta"]))
    return _save(path, arrays)


def _save(path: Path, arrays: dict) -> Path:
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)
    return path


def read_shard(path: str | Path) -> dict:
    """A shard's arrays (see the module docstring), checked for completeness and shape."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
    except FileNotFoundError:
        raise DataError(f"shard {str(path)!r} does not exist") from None
    except (OSError, ValueError, EOFError) as exc:
        raise DataError(f"shard {str(path)!r} is not a readable .npz ({exc})") from None
    missing = [f for f in FIELDS if f not in arrays]
    if missing:
        raise DataError(f"shard {str(path)!r}: fields {missing} missing")
    n = len(arrays["stamp"])
    wrong = [name for name in FIELDS if name not in ("lidar_points", "lidar_offsets", "meta")
             and len(arrays[name]) != n]
    if wrong or len(arrays["lidar_offsets"]) != n + 1 or arrays["lidar_offsets"][-1] != len(arrays["lidar_points"]):
        raise DataError(f"shard {str(path)!r}: {n} frames but fields {wrong or ['lidar_offsets']} disagree")
    arrays["meta"] = json.loads(str(arrays["meta"]))
    return arrays


def lidar_of(shard: dict, i: int) -> np.ndarray:
    """Frame i's LiDAR points (N, 4) float32."""
    a, b = shard["lidar_offsets"][i], shard["lidar_offsets"][i + 1]
    return shard["lidar_points"][a:b].astype(np.float32)


def summarize(paths: list[Path]) -> dict:
    """Frames, towns and label statistics of a set of shards."""
    frames, towns, weathers = 0, {}, {}
    speed, traffic, agents, reach = [], np.zeros(3), [], []
    for p in paths:
        s = read_shard(p)
        n = len(s["stamp"])
        frames += n
        towns[str(s["meta"].get("town"))] = towns.get(str(s["meta"].get("town")), 0) + n
        key = f"{s['meta'].get('weather')}/{s['meta'].get('daylight')}"
        weathers[key] = weathers.get(key, 0) + n
        speed.append(s["speed"])
        traffic += s["traffic"].sum(axis=0)
        agents.append((s["object_map"][..., 0] > 0.5).reshape(n, -1).sum(axis=1))
        reach.append(np.linalg.norm(s["waypoints"][:, -1], axis=1))
    if not frames:
        return {"frames": 0, "shards": len(paths)}
    speed, agents, reach = np.concatenate(speed), np.concatenate(agents), np.concatenate(reach)
    return {"shards": len(paths), "frames": frames, "frames_by_town": towns, "frames_by_weather": weathers,
            "speed_mean_mps": float(speed.mean()), "stopped_fraction": float((speed < STANDING).mean()),
            "red_light_fraction": float(traffic[0] / frames), "stop_sign_fraction": float(traffic[1] / frames),
            "junction_fraction": float(traffic[2] / frames), "agents_per_frame": float(agents.mean()),
            "last_waypoint_distance_mean_m": float(reach.mean())}
