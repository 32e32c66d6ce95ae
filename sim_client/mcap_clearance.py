"""How close the car came to what stands and moves round it (`m2da-mcap clearance`).

    m2da-mcap clearance drive.mcap
    m2da-mcap clearance drive.mcap --below 1.0 --from 90 --to 100

Every frame, the ego's body at its true pose (`truth/ego_pose`, the route's car size) against
each box of the truth (`truth/actors`: vehicles, walkers and static objects within the
recorder's radius): the least distance between the two boxes (m; 0 where they touch). One
line for each close pass, a stretch of frames in which an actor stays under `--below` m:
the actor, its kind, when the pass began and ended (s), and its least distance and when.
Then the drive's least distance to anything. A collision shows as a pass at 0.00; a near
miss is one the scorer does not count.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from client import foxglove
from m2da.geometry import box_corners, boxes_overlap, point_box_distance

from .mcap_lights import ego_pose, episode_of
from .mcap_tool import Drive, RecordingError

CLEARANCE_TOPICS = ("truth/ego_pose", "truth/actors")


def box_distance(box: np.ndarray, others: np.ndarray) -> np.ndarray:
    """The least distance (m) between a box (5,) [x, y, yaw, length, width] and each of
    `others` (N, 5): 0 where they touch. Between two rectangles apart it lies at a corner of one."""
    others = np.asarray(others, dtype=float).reshape(-1, 5)
    box = np.asarray(box, dtype=float).reshape(1, 5)
    own = point_box_distance(box_corners(box)[0], others).min(axis=1)  # its corners to each of them
    theirs = point_box_distance(box_corners(others).reshape(-1, 2), box)[0].reshape(-1, 4).min(axis=1)
    apart = np.minimum(own, theirs)
    return np.where(boxes_overlap(box, others)[0], 0.0, apart)


@dataclass
class Pass:
    """A stretch of frames in which one actor stayed under the threshold: times in s, distance in m."""

    actor: str
    kind: str
    start: float
    end: float
    least: float
    at: float


def distances(drive: Drive, start: float = 0.0, end: float = math.inf) -> Iterator[tuple[float, str, str, float]]:
    """(t s, actor id, kind, distance m) for each truth actor of each frame in start..end."""
    poses = drive.ego_poses()
    size = episode_of(drive).world.ego_params
    for stamp, data in poses:
        t = stamp * 1e-9
        if t < start - 1e-6:
            continue
        if t > end + 1e-6:
            break
        actors = drive.at("truth/actors", stamp)
        entities = SceneUpdate.FromString(actors).entities if actors is not None else []
        if not entities:
            continue
        boxes = np.array([foxglove.cube_box(e.cubes[0]) for e in entities])
        ego = np.array([*ego_pose(data), size.length, size.width])
        for entity, distance in zip(entities, box_distance(ego, boxes)):
            kind = next((kv.value for kv in entity.metadata if kv.key == "kind"), "?")
            yield t, entity.id.removeprefix("actor/"), kind, float(distance)


def close_passes(frames: Iterator[tuple[float, str, str, float]], below: float) -> tuple[list[Pass], tuple | None]:
    """The passes under `below` m, in the order they began, and the least (distance m, t s,
    actor, kind) of all frames (None for a drive with no actor in reach)."""
    if not below > 0:
        raise RecordingError(f"--below {below}: expected a positive distance in m")
    open_passes: dict[str, Pass] = {}
    passes: list[Pass] = []
    least = None
    last_t = None
    for t, actor, kind, distance in frames:
        if t != last_t and last_t is not None:  # a new frame: passes whose actor was not under below end
            for key in [k for k, p in open_passes.items() if p.end < last_t]:
                del open_passes[key]
        last_t = t
        if least is None or distance < least[0]:
            least = (distance, t, actor, kind)
        if distance >= below:
            continue
        current = open_passes.get(actor)
        if current is None:
            open_passes[actor] = current = Pass(actor, kind, t, t, distance, t)
            passes.append(current)
        current.end = t
        if distance < current.least:
            current.least, current.at = distance, t
    return passes, least


def clearance_lines(drive: Drive, below: float = 0.5, start: float = 0.0, end: float = math.inf) -> Iterator[str]:
    """The lines of `m2da-mcap clearance`."""
    passes, least = close_passes(distances(drive, start, end), below)
    yield f"{'actor':>8} {'kind':<10} {'from s':>8} {'to s':>8} {'least m':>8} {'at s':>8}"
    for p in passes:
        yield f"{p.actor:>8} {p.kind:<10} {p.start:8.2f} {p.end:8.2f} {p.least:8.2f} {p.at:8.2f}"
    if least is None:
        yield "no actor in reach of the car"
    else:
        distance, t, actor, kind = least
        yield (f"{len(passes)} pass(es) under {below:g} m; the least distance {distance:.2f} m, "
               f"to {kind} {actor} at {t:.2f} s")
