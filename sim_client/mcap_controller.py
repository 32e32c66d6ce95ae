"""The controller stepped again over a recorded drive (`m2da-mcap controller`).

    m2da-mcap controller drive.mcap --from 80 --to 170 --every 2
    m2da-mcap controller drive.mcap --set controller.nudge_after=10 --from 80 --to 170

A service drive records what the model answered each frame (plan, traffic outputs, tracks)
beside what the car sensed (state, LiDAR) and what the controller did (control). The
controller is numpy only, so it can run again on those recorded inputs, frame by frame from
the drive's start, without the model or a service, in about a tenth of the drive's time:

- With the config that drove, every control must come out as recorded. A change to
  `m2da.controller` that does not mean to change driving is checked so, on real drives.
- With `--set controller.FIELD=VALUE`, it says what the changed controller would have done.
  That is open loop: from the first frame whose control differs, the car would have moved
  otherwise, and the recorded inputs after it are those of the drive that happened.
- With `--set tracker.detections=lidar`, the tracks are not the recorded ones: a tracker
  runs on the recorded LiDAR's clusters as the pipeline would (`m2da.lidar_objects`).

The config: the one the service drove with, which recordings keep since session 23
(metadata `drive.model_config`); with `--checkpoint` (which older ones need), the one this
code runs that checkpoint with, which must be the checkpoint that drove (its digest is
checked). The two differ where a default changed since the drive for a field the checkpoint
does not store (`controller.commit_after` was 2 m in session 25 and 1 m since): a line on
stderr names each such field.

One line every `--every` s of simulated time and at the first difference: speed (m/s), the
recorded and the replayed control (reason, target speed m/s, brake, steer), the replayed
free distance along the plan (m) and the nudge's sideways offset (m, + left); '*' marks a
line whose controls differ. Then a summary.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from client import foxglove
from client.messages import Control, Plan, State, Traffic
from m2da.agents import Agents
from m2da.config import CONFIG_KEY, ConfigError, M2DAConfig, config_differences, override
from m2da.controller import Controller
from m2da.free_space import scan_free
from m2da.preprocess import lidar_bev, static_obstacles
from m2da.tracking import Tracks

from .mcap_tool import DriveStream, RecordingError

CONTROLLER_TOPICS = ("truth/route", "results/route")  # what the first read keeps; the rest streams
# most difference of steer, throttle, brake or target speed (m/s) that is the same control. Until
# session 23 the plan was recorded to 0.1 mm, which moved the throttle by up to 1.3e-3 (`long10` route
# 8) and once flipped a brake at its threshold (1 frame of 11,503); it is recorded unrounded since
TOLERANCE = 5e-3
HEADER = (f"{'t s':>8} {'v m/s':>5}  {'recorded':<10} {'target':>6} {'brake':>5} {'steer':>6}  "
          f"{'replayed':<10} {'target':>6} {'brake':>5} {'steer':>6} {'free m':>6} {'nudge':>6}")


@dataclass
class Step:
    """One frame: t (s), speed (m/s), the recorded `Control` message and the replayed
    `m2da.controller.Control`, the nudge's offset (m) and whether the two differ."""

    t: float
    speed: float
    recorded: Control
    replayed: object
    nudge: float
    differs: bool


def drive_config(metadata: dict, checkpoint: str | Path | None, settings: list[str]) -> M2DAConfig:
    """The config the drive's service ran with (`drive.model_config`), or `checkpoint`'s,
    with `settings` ('controller.nudge_after=10') applied."""
    drive = metadata.get("drive", {})
    if checkpoint is not None:
        cfg = checkpoint_config(checkpoint, drive.get("checkpoint_digest"))
    elif (cfg := recorded_config(metadata)) is None:
        raise RecordingError("the recording keeps no model config (recorded before session 23): give the "
                             f"checkpoint that drove it, --checkpoint {drive.get('checkpoint', 'PATH')}")
    try:
        return override(cfg, *settings)
    except ConfigError as exc:
        raise RecordingError(f"--set: {exc}") from None


def config_note(metadata: dict, checkpoint: str | Path | None) -> str | None:
    """A line naming the fields in which the config the drive recorded differs from the one
    this code runs the drive's checkpoint with (`checkpoint`, else the recorded path where that
    file is still the one that drove), or None where they agree or either is missing. A
    default changed since the drive, for a field the checkpoint does not store, is such a
    field: the replay steps the recorded value unless given `--checkpoint`."""
    drive = metadata.get("drive", {})
    path = checkpoint if checkpoint is not None else drive.get("checkpoint")
    if path is None or not Path(path).is_file() or (recorded := recorded_config(metadata)) is None:
        return None
    try:
        now = checkpoint_config(path, drive.get("checkpoint_digest"))
    except RecordingError:
        return None  # another file at the recorded path (--checkpoint's own errors are drive_config's)
    diffs = config_differences(recorded.to_dict(), now.to_dict(), ("recorded", "now"))
    if not diffs:
        return None
    which = ("this code's is replayed" if checkpoint is not None
             else f"the recorded one is replayed; --checkpoint {path} for this code's")
    return f"the drive's config differs from this code's for its checkpoint ({which}): " + "; ".join(diffs)


def recorded_config(metadata: dict) -> M2DAConfig | None:
    """The model config the drive's service ran with, where the recording keeps it."""
    text = metadata.get("drive", {}).get("model_config")
    return _config_from_json(text) if text else None


@functools.lru_cache(maxsize=4)
def _config_from_json(text: str) -> M2DAConfig:
    """Parsed once per drive: `m2da-mcap render --video` asks on every frame."""
    try:
        return M2DAConfig.from_dict(json.loads(text))
    except (ValueError, ConfigError) as exc:
        raise RecordingError(f"the recording's model config does not read ({exc})") from None


def lidar_points(lidar: bytes | None, cfg: M2DAConfig) -> np.ndarray | None:
    """The points (N, 4) of a recorded LiDAR message, or None where there is none or the
    model reads no LiDAR."""
    if lidar is None or "lidar" not in cfg.fusion.views:
        return None
    return foxglove.decode_pointcloud(lidar)[1]


def lidar_input(lidar: bytes | None, cfg: M2DAConfig) -> np.ndarray | None:
    """The BEV (2, rows, cols) that `m2da.pipeline` makes of a recorded LiDAR message, or None
    where there is none or the model reads no LiDAR."""
    points = lidar_points(lidar, cfg)
    return None if points is None else lidar_bev(points, cfg.lidar)


def obstacle_cells(lidar: bytes, cfg: M2DAConfig) -> np.ndarray | None:
    """The LiDAR's obstacle cells (N, 2) m in the ego frame, as `m2da.pipeline` gives them to
    the controller, or None where the model reads no LiDAR or the controller takes none."""
    return static_obstacles(lidar_input(lidar, cfg), cfg.lidar, cfg.controller.lidar_obstacle_points)


@functools.lru_cache(maxsize=4)
def checkpoint_config(path: str | Path, digest: str | None) -> M2DAConfig:
    """The model config in a checkpoint's safetensors header, read without torch; `digest`
    (sha256 hex, the drive's) must be the file's where given. Read and hashed once per
    (path, digest): `drive_config` and `config_note` both ask for it."""
    path = Path(path)
    try:
        data = path.read_bytes()
        size = int.from_bytes(data[:8], "little")
        meta = json.loads(data[8:8 + size])["__metadata__"]
        cfg = M2DAConfig.from_dict(json.loads(meta[CONFIG_KEY]))
    except OSError as exc:
        raise RecordingError(f"--checkpoint {str(path)!r}: {exc.strerror}") from None
    except (ValueError, KeyError, TypeError, ConfigError) as exc:
        raise RecordingError(f"--checkpoint {str(path)!r}: no model config in a safetensors header ({exc})") from None
    own = hashlib.sha256(data).hexdigest()
    if digest and own != digest:
        raise RecordingError(f"--checkpoint {str(path)!r} has digest {own[:12]}, the drive ran {digest[:12]}")
    return cfg


def replay_controller(stream: DriveStream, cfg: M2DAConfig, end: float = math.inf) -> Iterator[Step]:
    """Step a fresh controller over every answered frame of `stream` up to `end` s, with the
    inputs `m2da.pipeline` gave it: the recorded plan, traffic outputs, tracks, speed and
    compass, and the LiDAR's obstacle cells where the model reads the LiDAR. With
    `tracker.detections` 'lidar' the tracks are those of a fresh tracker on the recorded
    LiDAR's clusters, as the pipeline makes them (so a drive recorded with the object map's
    tracks can be asked what LiDAR tracks would have done)."""
    controller = Controller(cfg.controller)
    agents = Agents(cfg) if cfg.tracker.detections == "lidar" else None
    min_points = cfg.controller.lidar_obstacle_points
    answered = 0
    for stamp in stream.frames():
        if stamp * 1e-9 > end:
            break
        recorded = stream.exact("/control", stamp)
        parts = {s: stream.exact(s, stamp) for s in ("/state", "/plan", "/traffic", "/objects", "/sensor/lidar")}
        if recorded is None or any(parts[s] is None for s in ("/state", "/plan", "/traffic")):
            continue  # no answer for this frame (the car braked without one)
        answered += 1
        state, traffic = State.decode(parts["/state"]), Traffic.decode(parts["/traffic"])
        points = lidar_points(parts["/sensor/lidar"], cfg)
        bev = None if points is None else lidar_bev(points, cfg.lidar)
        static = static_obstacles(bev, cfg.lidar, min_points)
        tracks = None
        if agents is not None and bev is not None:
            _, tracks = agents.track_lidar(bev, scan_free(points, cfg.lidar), state.speed, state.pose[2], stamp)
        elif parts["/objects"] is not None:
            a = foxglove.decode_objects(parts["/objects"])
            tracks = Tracks(a.track_ids, a.tracks.astype(float), a.velocity.astype(float), a.predicted.astype(float),
                            a.missed.astype(float))
        replayed = controller.step(np.array(Plan.decode(parts["/plan"]).waypoints), state.speed,
                                   np.array([traffic.red_light, traffic.stop_sign, traffic.junction]), tracks, stamp,
                                   static, state.pose[2])
        old = Control.decode(recorded)
        differs = old.reason != replayed.reason or any(
            abs(getattr(old, name) - getattr(replayed, name)) > TOLERANCE
            for name in ("steer", "throttle", "brake", "target_speed"))
        yield Step(stamp * 1e-9, state.speed, old, replayed, controller.nudge.offset, differs)
    if not answered:
        raise RecordingError(f"recording {str(stream.path)!r} has no service answers to step the controller on "
                             "(was it driven by the expert?)")


def controller_lines(steps: Iterator[Step], start: float = 0.0, every: float = 0.5) -> Iterator[str]:
    """The lines of `m2da-mcap controller` from `start` s, the header first, a summary last."""
    if every <= 0:
        raise RecordingError(f"--every {every}: expected a positive number of seconds")
    yield HEADER
    count = differ = 0
    first: Step | None = None
    next_line = start
    for step in steps:
        count += 1
        differ += step.differs
        is_first = step.differs and first is None
        first = step if is_first else first
        due = step.t >= next_line - 1e-9
        if step.t < start - 1e-9 or not (is_first or due):
            continue
        next_line = step.t + every if due else next_line
        r, c = step.recorded, step.replayed
        yield (f"{step.t:8.2f} {step.speed:5.2f}  {r.reason:<10} {r.target_speed:6.2f} {r.brake:5.2f} {r.steer:+6.2f}  "
               f"{c.reason:<10} {c.target_speed:6.2f} {c.brake:5.2f} {c.steer:+6.2f} {c.s1:6.1f} {step.nudge:+6.2f}"
               + ("  *" if step.differs else ""))
    if first is None:
        yield f"{count} frames stepped: every control as recorded"
    else:
        yield (f"{count} frames stepped, {differ} differ; the first at {first.t:.2f} s (recorded "
               f"{first.recorded.reason}, replayed {first.replayed.reason}); after it the replay is open loop")
