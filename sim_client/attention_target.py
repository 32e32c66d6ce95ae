"""A synthetic driver-attention target for the front camera, from what the simulator knows.

No human gaze data is reachable here, so this is a prior, not gaze: Gaussian mass

  - at the route's look-ahead point (where the path goes, ~1.5 s ahead, at least 8 m),
  - at the traffic light or stop sign of the next junction on the route within 35 m,
  - at every vehicle and pedestrian in view, weighted by risk: closeness to the ego's
    path (lateral offset) and time to collision along it,

then blurred (as the public DA datasets smooth their fixation maps) and scaled to a
maximum of 1. Output: (H/4, W/4) float32 over the full front image.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .camera import CAMERAS, camera_pose, project, to_camera
from .world import World

FRONT = next(c for c in CAMERAS if c.name == "front")
SCALE = 4  # target pixels are SCALE x SCALE image pixels
ROUTE_WEIGHT, SIGN_WEIGHT = 1.0, 0.8
LIGHT_HEIGHT, SIGN_HEIGHT, AGENT_HEIGHT = 4.0, 2.0, 0.9  # m above ground where attention lands
SIGN_RANGE, AGENT_RANGE = 35.0, 40.0  # m


def attention_target(world: World, route_index: int) -> np.ndarray:
    """The target for the ego's current front frame; route_index: the ego's progress."""
    h, w = FRONT.height // SCALE, FRONT.width // SCALE
    ego = (world.ego.x, world.ego.y, world.ego.yaw)
    position, yaw = camera_pose(FRONT, ego)
    route = world.route
    s = route.s
    here = s[route_index]
    spots: list[tuple[np.ndarray, float, float]] = []  # (world xyz, weight, sigma in image pixels)

    ahead = route.points[min(np.searchsorted(s, here + max(8.0, 1.5 * world.ego.speed)), len(s) - 1)]
    spots.append((np.array([*ahead, 0.0]), ROUTE_WEIGHT, 45.0))
    spots += _junction_spots(world, route_index, here)
    spots += _agent_spots(world, route_index)

    target = np.zeros((h, w), np.float32)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    for xyz, weight, sigma in spots:
        cam = to_camera(xyz[None], position, yaw)
        if cam[0, 2] < 1.0:
            continue
        u, v = project(FRONT, cam)[0] / SCALE
        sig = sigma / SCALE
        if not (-2 * sig < u < w + 2 * sig and -2 * sig < v < h + 2 * sig):
            continue
        target += weight * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * sig * sig))
    target = cv2.GaussianBlur(target, (0, 0), 2.0)
    peak = target.max()
    if peak <= 0:  # nothing in view (e.g. a sharp turn): a centre bias, as fixation maps have
        target = np.exp(-((xx - w / 2) ** 2 + (yy - h * 0.55) ** 2) / (2 * (w / 6) ** 2)).astype(np.float32)
        peak = target.max()
    return target / peak


def _junction_spots(world: World, route_index: int, here: float) -> list:
    route, town = world.route, world.town
    entry = route.next_junction_entry(route_index)
    if entry is None or route.s[entry] - here > SIGN_RANGE:
        return []
    lane = town.lanes[int(route.lanes[entry - 1])]
    if lane.is_connector:
        return []
    jn = lane.end_junction
    spots = []
    for light in world.ground.lights:
        if light.junction == jn and light.road == lane.road:
            spots.append((np.array([*light.position, LIGHT_HEIGHT]), SIGN_WEIGHT, 25.0))
    for sign in world.ground.signs:
        if sign.junction == jn and sign.road == lane.road:
            spots.append((np.array([*sign.position, SIGN_HEIGHT]), SIGN_WEIGHT, 25.0))
    return spots


def _agent_spots(world: World, route_index: int) -> list:
    boxes, kinds, velocity, _ = world.actor_arrays()
    if not len(boxes):
        return []
    ego = world.ego
    rel = world.to_ego(boxes[:, :2])
    path = world.to_ego(world.route.points[route_index:route_index + 60])
    spots = []
    for (x, y), box, kind, vel in zip(rel, boxes, kinds, velocity):
        if kind not in ("vehicle", "pedestrian") or not 0 < x < AGENT_RANGE or abs(y) > x + 5:
            continue
        lateral = float(np.min(np.linalg.norm(path - [x, y], axis=1))) if len(path) else abs(y)
        closing = ego.speed - (vel[0] * math.cos(ego.yaw) + vel[1] * math.sin(ego.yaw))
        ttc = x / closing if closing > 0.1 else math.inf
        risk = math.exp(-lateral / 2.5) * (0.4 + 0.6 * math.exp(-ttc / 4.0)) * math.exp(-x / 30.0)
        if risk < 0.05:
            continue
        size = max(box[3], box[4]) if kind == "vehicle" else 1.0
        sigma = float(np.clip(FRONT.focal * size / max(x, 1.0) / 2, 12.0, 80.0))
        spots.append((np.array([box[0], box[1], AGENT_HEIGHT]), risk, sigma))
    return spots
