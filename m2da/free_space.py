"""Free space: where the LiDAR lately saw through to the ground, in the tracker's ground frame.

A cluster of obstacle cells that fills cells seen free a moment ago moved there. The side
of a parked car that comes into view as the ego drives by was hidden behind the car itself
and never seen free, though its centre slides along as a car's would. So each cluster gets,
as its detection score, the fraction of its cells seen free within `tracker.free_memory`
seconds, and `AgentTracker` outputs a LiDAR track only once its clusters showed it
(`tracker.free_fraction`, `tracker.evidence_hits`).

A scan is seen free per azimuth sector (`SECTORS`): from the sector's nearest ground return
out to whichever comes first, its farthest ground return or its nearest obstacle return
(z from `lidar.split_height` to `lidar.max_height`), less `RANGE_MARGIN`. A cell is free only
where its neighbour sectors say so too (`SECTOR_MARGIN` each way), since the compass's
0.01 rad of noise turns the scan by about a sector a frame. A surface seen aslant (a parked
car's side from behind it) ends a sector's free range only where the sector meets it, so
the cells just beside it are free in one scan and hold its points in the next, as the grid
turns and shifts: a free cell must lie `CLEARANCE` m from every cell not free. Memory is a
grid fixed to the ground that scrolls with the ego, so what was seen free stays where it was.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy import ndimage

from .config import LidarConfig
from .preprocess import SensorError, bev_cell_center

SECTORS = 720  # 0.5 degrees each
SECTOR_MARGIN = 3  # sectors each side that must also be free: 1.5 degrees, 3 sigma of the compass
RANGE_MARGIN = 0.5  # m short of the nearest obstacle return: range noise and a frame's drift
CLEARANCE = 0.3  # m that a free cell keeps from every cell not free: a surface seen aslant (below)


@functools.lru_cache(maxsize=4)
def _cells(lidar: LidarConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per BEV cell, flattened: x and y (m, ego frame, float32), range (m), sector; and the
    disc of cells (bool) that `CLEARANCE` spans."""
    rows, cols = lidar.grid
    x, y = (v.ravel().astype(np.float32) for v in bev_cell_center(*np.mgrid[0:rows, 0:cols], lidar))
    r = math.ceil(CLEARANCE / lidar.resolution)
    disc = np.hypot(*np.mgrid[-r:r + 1, -r:r + 1]) * lidar.resolution <= CLEARANCE
    return x, y, np.hypot(x, y), _sector(x, y), disc


def scan_free(points: np.ndarray, lidar: LidarConfig) -> np.ndarray:
    """Points (N, >=3) [x, y, z] in the ego frame (the LiDAR above the origin) -> the BEV
    cells (rows, cols) bool that this scan saw free, `CLEARANCE` m from every other cell."""
    if not isinstance(points, np.ndarray) or points.ndim != 2 or points.shape[1] < 3:
        raise SensorError(f"lidar points of shape {getattr(points, 'shape', None)}: expected (N, 3) or (N, 4)")
    x, y, z = (points[:, i].astype(np.float32, copy=False) for i in range(3))
    keep = np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & (z >= lidar.min_height)
    x, y, z = x[keep], y[keep], z[keep]
    r = np.hypot(x, y)
    sector = _sector(x, y)
    ground = z < lidar.split_height
    obstacle = ~ground & (z < lidar.max_height)
    nearest = np.full(SECTORS, np.inf, np.float32)
    np.minimum.at(nearest, sector[ground], r[ground])
    farthest = np.zeros(SECTORS, np.float32)
    np.maximum.at(farthest, sector[ground], r[ground])
    blocked = np.full(SECTORS, np.inf, np.float32)
    np.minimum.at(blocked, sector[obstacle], r[obstacle])
    limit = np.minimum(farthest, blocked) - RANGE_MARGIN
    span = 2 * SECTOR_MARGIN + 1
    limit = ndimage.minimum_filter1d(limit, span, mode="wrap")
    nearest = ndimage.maximum_filter1d(nearest, span, mode="wrap")
    _, _, ranges, sectors, disc = _cells(lidar)
    free = ((ranges >= nearest[sectors]) & (ranges < limit[sectors])).reshape(lidar.grid)
    return ndimage.binary_erosion(free, disc, border_value=1)


def _sector(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return ((np.arctan2(y, x) + math.pi) * (SECTORS / math.tau)).astype(np.int64) % SECTORS


class FreeSpace:
    """update(free, ground_pose, stamp) -> seconds (rows, cols) since each BEV cell was last
    seen free before this scan (inf where not within `memory`); then remembers this scan's
    free cells (`scan_free`)."""

    def __init__(self, lidar: LidarConfig, memory: float):
        self.lidar, self.memory = lidar, memory
        self.cell_x, self.cell_y, ranges, _, _ = _cells(lidar)
        reach = max(float(ranges.max()), 1.0)
        self.recentre = reach / 2  # m the ego may drive from the grid's centre before it scrolls
        self.size = int(math.ceil(2 * (reach + self.recentre) / lidar.resolution)) + 2
        self.reset()

    def reset(self) -> None:
        self.seen = np.full((self.size, self.size), -np.inf)  # seconds, the last time each cell was free
        self.centre: np.ndarray | None = None  # ground position (m) of the grid's centre cell
        self.stamp: int | None = None

    def update(self, free: np.ndarray, ground_pose: tuple[float, float, float], stamp: int) -> np.ndarray:
        """free (rows, cols) bool from `scan_free`; ground_pose (x, y, yaw) from
        `m2da.odometry`; stamp in integer ns. A stamp that does not advance starts afresh, as
        the tracker does."""
        if self.stamp is not None and stamp <= self.stamp:
            self.reset()
        self.stamp = stamp
        now = stamp * 1e-9
        x, y, yaw = ground_pose
        self._scroll(np.array([x, y]))
        res = self.lidar.resolution
        c, s = math.cos(yaw) / res, math.sin(yaw) / res  # ground cells per metre, turned
        half = self.size // 2
        i = np.floor(c * self.cell_x - s * self.cell_y + ((x - self.centre[0]) / res + half)).astype(np.int32)
        j = np.floor(s * self.cell_x + c * self.cell_y + ((y - self.centre[1]) / res + half)).astype(np.int32)
        flat = i * self.size + j
        seen = self.seen.reshape(-1)
        age = now - seen[flat]
        age[age > self.memory] = np.inf
        seen[flat[free.reshape(-1)]] = now
        return age.reshape(self.lidar.grid)

    def _scroll(self, position: np.ndarray) -> None:
        """Keep the ego within `recentre` m of the grid's centre, moving the grid by whole cells."""
        res = self.lidar.resolution
        if self.centre is None:
            self.centre = np.round(position / res) * res
            return
        shift = np.round((position - self.centre) / res).astype(int)
        if np.abs(shift).max() * res <= self.recentre:
            return
        moved = np.full_like(self.seen, -np.inf)
        di, dj = shift
        n = self.size
        if abs(di) < n and abs(dj) < n:
            moved[max(-di, 0):n - max(di, 0), max(-dj, 0):n - max(dj, 0)] = \
                self.seen[max(di, 0):n - max(-di, 0), max(dj, 0):n - max(-dj, 0)]
        self.seen = moved
        self.centre = self.centre + shift * res
