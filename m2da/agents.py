"""One vehicle's agents over time: its ground pose by dead reckoning, then the tracker on
the object map's detections or on the LiDAR's clusters (`tracker.detections`).

The service's pipeline and the replay of a recorded drive (`m2da-mcap controller`) both
track through this, so a replay makes the tracks the drive made.
"""

from __future__ import annotations

import numpy as np

from .config import M2DAConfig
from .free_space import FreeSpace
from .lidar_objects import lidar_detections
from .odometry import Odometry
from .tracking import AgentTracker, Tracks


class Agents:
    """track(detections, ...) or track_lidar(bev, free, ...) each frame -> Tracks."""

    def __init__(self, cfg: M2DAConfig):
        self.cfg = cfg
        self.odometry = Odometry()  # the tracker's ground frame, smoother than GNSS
        self.tracker = AgentTracker(cfg.tracker)
        lidar = cfg.tracker.detections == "lidar"
        self.free_space = FreeSpace(cfg.lidar, cfg.tracker.free_memory) if lidar else None

    def track(self, detections: np.ndarray, speed: float, yaw: float, stamp: int) -> Tracks:
        """detections (N, 7) in the ego frame (`m2da.objects.decode`); speed m/s; yaw rad
        (compass); stamp ns."""
        return self.tracker.update(detections, self.odometry.step(speed, yaw, stamp), stamp)

    def track_lidar(self, bev: np.ndarray, free: np.ndarray, speed: float, yaw: float,
                    stamp: int) -> tuple[np.ndarray, Tracks]:
        """BEV (2, rows, cols) from `lidar_bev` and the cells (rows, cols) the same scan saw
        free (`m2da.free_space.scan_free`) -> the clusters (N, 7) (`m2da.lidar_objects`) and
        the tracks."""
        ground = self.odometry.step(speed, yaw, stamp)
        free_age = self.free_space.update(free, ground, stamp)
        detections = lidar_detections(bev, self.cfg.lidar, self.cfg.tracker,
                                      self.cfg.controller.lidar_obstacle_points, free_age)
        return detections, self.tracker.update(detections, ground, stamp)
