"""What stands beside the car's body, where the LiDAR cannot see it, and how sharply the car may turn toward it.

The LiDAR sits on the roof, 2.2 m up, and its lowest ray falls 25 degrees: within about 2.5 m
of it a car's body (up to 1 m from the ground) returns nothing. On `long10` route 3 (session
27) a nudge took the car past a broken-down car standing 30 degrees askew. Its rear corner
came along our right side 0.03-0.05 m off it; the LiDAR saw it to 2.3 m ahead of our centre
and, from 1.9 m, none of that car nearer than 2.2 m. The nudge ended, and pure pursuit
steered right (-0.31) at once, more sharply than the plan that the sweep had found free:
the car's inner side swept into the corner.

In the simulator's car (and a kinematic one) the centre moves along its heading, so a turn
of radius R swings the body about a point R to the side of its centre, and its inner side
sweeps every radius from R - w/2 out (w the body's width). A point g m off that side and
a m ahead of the centre stays at least m off it when

    R - w/2 >= (a^2 + g^2 - m^2) / (2 (g - m)),

and `steer_limits` turns that into the most steer toward each side, with m
`controller.side_margin`. The points are the centres of LiDAR cells (0.25 m in the shipped
`lite`), and what returned in a cell may lie half a cell nearer; route 3's corner lay 0.02-
0.04 m nearer still than the nearest return. The margin is 0.15 m: 0.2 m (the swept box's)
held route 6's car from the sharp right turn past its light pole that its drive of session 26
had made without touching it (-0.58 for -0.83 in the replay); driven so, it came out of the
turn 25 degrees off its route, into the lanes of the road it turned into, and stood there,
and an oncoming car struck it as it nudged on (DS 41.7, `2cdd9a9`). A point at or inside the
margin allows no turn toward it at all.

`SideMemory` keeps the points it was given in the band from the centre to the front and at
most `side_band` m off the sides, moves them with the car's own motion (speed and compass),
and forgets them once they leave the band, behind the centre (where a turn swings the body
away from them) or out of it. Out there the LiDAR sees whatever stands; a memory over the
whole field would keep the trails of every car that drives by. Standing (below 0.1 m/s)
moves nothing: the measured speed is noisy, and a car at rest keeps what it has beside it.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import heading_vector, wrap_angle

GRID = 0.05  # m: remembered points nearer each other than this are one


class SideMemory:
    """update(points, speed, yaw, stamp) -> the points (N, 2) m in the ego frame beside the body, seen or remembered."""

    def __init__(self, band: float, body: tuple[float, float], standing: float):
        """band: m off the body's sides (0: none); body: (length, width) m; standing: m/s below
        which the car has not moved."""
        self.band = band
        self.standing = standing
        self.front = body[0] / 2  # m: the body's front from its centre
        self.half_width = body[1] / 2
        self.points = np.zeros((0, 2))  # m, ego frame at the last update
        self.last: tuple[int, float, float | None] | None = None  # (stamp ns, speed m/s, yaw rad) of the last update

    def update(self, points: np.ndarray, speed: float, yaw: float | None, stamp: int) -> np.ndarray:
        """points (N, 2) m ego frame now; speed m/s; yaw: the compass (rad; None: the car has
        not turned); stamp ns. Returns the points (M, 2) in the band, those given with those remembered."""
        if self.band <= 0:
            return np.zeros((0, 2))
        if self.last is not None:
            self._move(stamp, speed, yaw)
        self.last = (stamp, speed, yaw)
        both = np.vstack([points, self.points])  # those given first: a point given now is kept as given
        both = both[self._within(both)]
        _, first = np.unique(np.round(both / GRID).astype(np.int64), axis=0, return_index=True)
        self.points = both[np.sort(first)]
        return self.points

    def _move(self, stamp: int, speed: float, yaw: float | None) -> None:
        """Move the remembered points into the car's frame now: it drove the mean of the two
        speeds for the time between, along the mean of the two headings."""
        last_stamp, last_speed, last_yaw = self.last
        turned = 0.0 if yaw is None or last_yaw is None else wrap_angle(yaw - last_yaw)
        mean_speed = (speed + last_speed) / 2
        driven = mean_speed * (stamp - last_stamp) * 1e-9 if mean_speed >= self.standing else 0.0
        shifted = self.points - driven * heading_vector(turned / 2)
        c, s = math.cos(turned), math.sin(turned)
        self.points = shifted @ np.array([[c, -s], [s, c]])  # rotated by -turned

    def _within(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: from the body's centre to its front, at most `band` m off its sides."""
        return (points[:, 0] > 0) & (points[:, 0] <= self.front) & (np.abs(points[:, 1]) <= self.half_width + self.band)


def steer_limits(points: np.ndarray, width: float, margin: float, wheelbase: float,
                 max_steer: float) -> tuple[float, float]:
    """The most steer (in [0, 1], steer 1 turning the wheels `max_steer` rad) to the left and to
    the right that keeps the inner side of a body `width` m wide at least `margin` m off each
    of `points` (N, 2) m in the ego frame (x > 0, beside it: from `SideMemory`), for a car of
    `wheelbase` m whose centre moves along its heading."""
    limits = []
    for side in (1.0, -1.0):
        beside = points[points[:, 1] * side > 0]
        gap = np.abs(beside[:, 1]) - width / 2
        if len(beside) == 0:
            limits.append(1.0)
        elif (gap <= margin).any():
            limits.append(0.0)
        else:  # m: the sharpest turn that keeps the margin
            radius = (beside[:, 0] ** 2 + gap ** 2 - margin ** 2) / (2 * (gap - margin)) + width / 2
            limits.append(min(1.0, math.atan(wheelbase / radius.max()) / max_steer))
    return limits[0], limits[1]
