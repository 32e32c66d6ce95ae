"""Sample frames as PNG: the three cameras, the LiDAR bird's-eye view, and a top-down map
of the town with the route, the ego and every actor."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from m2da.geometry import box_corners

from .sensors import SensorFrame
from .world import World

KIND_COLORS = {"vehicle": (60, 120, 255), "pedestrian": (255, 200, 40), "static": (150, 150, 150)}


def lidar_bev_image(points: np.ndarray, size: int = 300, extent: float = 50.0) -> np.ndarray:
    """Points (N, 4) ego frame -> size x size RGB, ego at the centre, forward up, coloured by height."""
    img = np.zeros((size, size, 3), np.uint8)
    scale = size / (2 * extent)
    u = (size / 2 - points[:, 1] * scale).astype(int)
    v = (size / 2 - points[:, 0] * scale).astype(int)
    keep = (u >= 0) & (u < size) & (v >= 0) & (v < size)
    z = np.clip(points[keep, 2] / 2.5, 0, 1)
    img[v[keep], u[keep]] = np.column_stack([255 * z, 255 * (1 - np.abs(z - 0.5) * 2), 255 * (1 - z)]).astype(np.uint8)
    cv2.rectangle(img, (size // 2 - 3, size // 2 - 6), (size // 2 + 3, size // 2 + 6), (255, 255, 255), 1)
    return img


def topdown_image(world: World, size: int = 300, extent: float = 60.0) -> np.ndarray:
    """Map around the ego (world north up): roads, route, ego (white) and actors by kind."""
    img = np.full((size, size, 3), (45, 70, 40), np.uint8)
    scale = size / (2 * extent)
    cx, cy = world.ego.x, world.ego.y

    def px(xy):
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return np.column_stack([(xy[:, 0] - cx) * scale + size / 2, size / 2 - (xy[:, 1] - cy) * scale]) \
            .round().astype(np.int32)

    for road in world.town.roads:
        cv2.polylines(img, [px(road.centerline)], False, (80, 80, 80), max(int(2 * road.half_width * scale), 1))
    for jn in world.town.junctions:
        c = px(jn.center)[0]
        cv2.circle(img, (int(c[0]), int(c[1])), int(jn.radius * scale), (80, 80, 80), -1)
    cv2.polylines(img, [px(world.route.points)], False, (40, 200, 255), 1)
    for light in world.ground.lights:
        state = world.town.junctions[light.junction].light_state(light.road, world.time)
        color = {"red": (255, 0, 0), "yellow": (255, 210, 0), "green": (0, 255, 0)}[state]
        c = px(light.position)[0]
        cv2.circle(img, (int(c[0]), int(c[1])), 3, color, -1)
    for a in world.actors:
        cv2.fillPoly(img, [px(box_corners(a.box)[0])], KIND_COLORS[a.kind])
    cv2.fillPoly(img, [px(box_corners(world.ego.box(world.ego_params))[0])], (255, 255, 255))
    return img


def frame_image(world: World, frame: SensorFrame) -> np.ndarray:
    """One RGB mosaic: cameras on top (left, front, right at 400x300), LiDAR BEV and map below."""
    cams = [cv2.resize(frame.images[n], (400, 300), interpolation=cv2.INTER_AREA) for n in ("left", "front", "right")]
    top = np.hstack(cams)
    bottom = np.hstack([lidar_bev_image(frame.lidar), topdown_image(world),
                        np.zeros((300, 600, 3), np.uint8)])
    info = [f"t={world.time:6.1f} s  speed={world.ego.speed:4.1f} m/s", f"command: {frame.command}",
            f"target point: ({frame.target_point[0]:.1f}, {frame.target_point[1]:.1f}) m",
            f"{world.cfg.weather}, {world.cfg.daylight}, {world.cfg.density}"]
    for i, line in enumerate(info):
        cv2.putText(bottom, line, (620, 40 + 30 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (230, 230, 230), 1, cv2.LINE_AA)
    return np.vstack([top, bottom])


def write_frame(path: Path, world: World, frame: SensorFrame) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(frame_image(world, frame), cv2.COLOR_RGB2BGR))
    return path
