"""Dead reckoning: the ego's pose in a local frame, from its speedometer and compass.

The tracker moves detections into a frame fixed to the ground so that what stands stays
still while the ego drives by. GNSS gives that frame with 0.3 m of white noise a frame in
the simulator (as in CARLA), which the tracker would read as walkers and posts jumping by
up to 6 m/s at 20 Hz. Speed (0.05 m/s of noise) and compass (0.01 rad) integrated over
the few seconds that a track lives drift by centimetres instead. The frame's origin is where
the odometry started, so it is no world frame; tracks are output in the ego frame anyway.
"""

from __future__ import annotations

import math


class Odometry:
    """step(speed m/s, yaw rad, stamp ns) -> pose (x, y, yaw) in the odometry's frame (m, rad)."""

    def __init__(self):
        self.pose: tuple[float, float, float] | None = None
        self.stamp: int | None = None

    def step(self, speed: float, yaw: float, stamp: int) -> tuple[float, float, float]:
        """Drive from the last pose at `speed` along the mean of the last and this heading.
        The first step, or one whose stamp does not advance (a new route), starts at the origin."""
        if self.pose is None or stamp <= self.stamp:
            self.pose = (0.0, 0.0, yaw)
        else:
            x, y, last = self.pose
            dt = (stamp - self.stamp) * 1e-9
            heading = last + 0.5 * math.remainder(yaw - last, math.tau)
            self.pose = (x + speed * dt * math.cos(heading), y + speed * dt * math.sin(heading), yaw)
        self.stamp = stamp
        return self.pose
