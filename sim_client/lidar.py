"""LiDAR by ray casting against the ground and every body's box, with noise and dropout.

32 channels from -25 to +10 degrees, `azimuths` rays per turn, range 50 m, mounted at
`height` m on the ego centre. Points come back in the ego frame (x forward, y left,
z up from the ground) as float32 (x, y, z, intensity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .scene import Prism


@dataclass(frozen=True)
class LidarSpec:
    channels: int = 32
    lower: float = math.radians(-25)
    upper: float = math.radians(10)
    azimuths: int = 1024
    max_range: float = 50.0
    height: float = 2.2

    def directions(self) -> np.ndarray:
        """Unit ray directions (channels, azimuths, 3) in the ego frame."""
        elev = np.linspace(self.lower, self.upper, self.channels)
        azim = np.linspace(-math.pi, math.pi, self.azimuths, endpoint=False)
        ce, se = np.cos(elev)[:, None], np.sin(elev)[:, None]
        return np.stack([ce * np.cos(azim)[None], ce * np.sin(azim)[None], np.broadcast_to(se, (self.channels,
                                                                                                  self.azimuths))], 2)


class Lidar:
    def __init__(self, spec: LidarSpec):
        self.spec = spec
        self.dirs = spec.directions()
        self.azim = np.linspace(-math.pi, math.pi, spec.azimuths, endpoint=False)

    def scan(self, ego: tuple[float, float, float], prisms: list[Prism], noise: float, dropout: float,
             rng: np.random.Generator) -> np.ndarray:
        """Points (N, 4) float32 in the ego frame for an ego at world (x, y, yaw)."""
        spec = self.spec
        h = spec.height
        dz = self.dirs[..., 2]
        rng_ground = np.where(dz < -1e-6, h / np.maximum(-dz, 1e-6), np.inf)
        best = np.minimum(rng_ground, spec.max_range + 1)
        intensity = np.where(np.isfinite(rng_ground), 0.3, 0.0)
        x, y, yaw = ego
        c, s = math.cos(yaw), math.sin(yaw)
        for p in prisms:
            rel = p.footprint - np.array([x, y])
            local = np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]])
            centre = local.mean(0)
            if np.hypot(*centre) > spec.max_range + 5:
                continue
            edge = local[1] - local[0]
            byaw = math.atan2(edge[1], edge[0])
            length = np.hypot(*edge)
            width = np.hypot(*(local[2] - local[1]))
            ang = np.arctan2(local[:, 1], local[:, 0])
            lo, hi = _angle_span(ang)
            cols = _columns(self.azim, lo, hi)
            if len(cols) == 0:
                continue
            d = self.dirs[:, cols]  # (C, K, 3)
            t = _ray_box(d, centre, byaw, length, width, p.z0 - h, p.z1 - h)
            closer = t < best[:, cols]
            if closer.any():
                sub = best[:, cols]
                sub[closer] = t[closer]
                best[:, cols] = sub
                inten = intensity[:, cols]
                inten[closer] = 0.9 if p.kind == "vehicle" else 0.6
                intensity[:, cols] = inten
        hit = best <= spec.max_range
        if dropout > 0:
            hit &= rng.random(hit.shape) >= dropout
        r = best[hit] + rng.normal(0, noise, int(hit.sum()))
        pts = self.dirs[hit] * r[:, None]
        pts[:, 2] += h
        return np.column_stack([pts, intensity[hit]]).astype(np.float32)


def _angle_span(ang: np.ndarray) -> tuple[float, float]:
    """Smallest azimuth interval holding the corner angles (handles the +-pi seam)."""
    a = np.sort(ang)
    gaps = np.diff(np.concatenate([a, a[:1] + 2 * math.pi]))
    k = int(np.argmax(gaps))
    lo, hi = a[(k + 1) % len(a)], a[k]
    return lo, hi if hi >= lo else hi + 2 * math.pi


def _columns(azim: np.ndarray, lo: float, hi: float) -> np.ndarray:
    rel = (azim - lo) % (2 * math.pi)
    return np.nonzero(rel <= (hi - lo) + 1e-9)[0]


def _ray_box(d: np.ndarray, centre: np.ndarray, yaw: float, length: float, width: float, z0: float,
             z1: float) -> np.ndarray:
    """Distances along unit rays d (..., 3) from the origin to an oriented box; inf on a miss."""
    c, s = math.cos(yaw), math.sin(yaw)
    ox, oy = -centre[0], -centre[1]
    o = np.array([c * ox + s * oy, -s * ox + c * oy, 0.0])
    dl = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], -1)
    lo = np.array([-length / 2, -width / 2, z0])
    hi = np.array([length / 2, width / 2, z1])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o) / dl
        t2 = (hi - o) / dl
    tmin = np.nanmax(np.minimum(t1, t2), -1)
    tmax = np.nanmin(np.maximum(t1, t2), -1)
    return np.where((tmax >= np.maximum(tmin, 0)) & (tmin > 0), tmin, np.inf)
