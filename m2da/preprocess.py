"""Sensor preprocessing (numpy and OpenCV only): camera crops and the LiDAR BEV histogram.

Images stay uint8 HxWx3 RGB here; the model converts to float and normalises
(`m2da.model.M2DA.normalize`), so a batch travels and stacks as bytes.
"""

from __future__ import annotations

import cv2
import numpy as np

from .config import CameraConfig, LidarConfig


class SensorError(ValueError):
    """A sensor input has the wrong shape, type or values; the message says which."""


def _check_image(image: np.ndarray) -> None:
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise SensorError(f"image of shape {image.shape} and dtype {image.dtype}: expected HxWx3 uint8")


def center_crop(image: np.ndarray, resize: int, crop: int) -> np.ndarray:
    """Resize the short side to `resize`, then centre-crop `crop` x `crop`.

    Done on the matching region at full resolution: one bilinear resize to crop * 2^k
    (at most a 2x reduction, so bilinear does not alias), then k exact halvings by area
    averaging. This matches one area resize to within about 0.15 grey levels and costs a
    quarter of it. image: HxWx3 uint8 -> crop x crop x 3 uint8.
    """
    _check_image(image)
    h, w = image.shape[:2]
    side = min(h, w) * crop / resize
    if side < 1:
        raise SensorError(f"image of shape {image.shape} is too small to crop")
    top, left = (h - side) / 2, (w - side) / 2
    region = image[int(round(top)):int(round(top + side)), int(round(left)):int(round(left + side))]
    scale = 1
    while 2 * scale * crop < region.shape[0]:
        scale *= 2
    out = cv2.resize(region, (crop * scale, crop * scale), interpolation=cv2.INTER_LINEAR)
    while scale > 1:
        out = cv2.resize(out, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
        scale //= 2
    return out


def signal_band(image: np.ndarray, cfg: CameraConfig) -> np.ndarray:
    """The front image's band where traffic lights and stop signs stand (`cfg.signal_region`),
    resized to `cfg.signal_size`: HxWx3 uint8 -> rows x cols x 3 uint8 (area averaging when
    it shrinks, so a lamp of a few pixels keeps its colour)."""
    _check_image(image)
    h, w = image.shape[:2]
    top, bottom, left, right = cfg.signal_region
    band = image[int(round(top * h)):int(round(bottom * h)), int(round(left * w)):int(round(right * w))]
    rows, cols = cfg.signal_size
    if band.shape[0] < 1 or band.shape[1] < 1:
        raise SensorError(f"image of shape {image.shape} is too small for the signal band {cfg.signal_region}")
    if band.shape[:2] == (rows, cols):
        return np.ascontiguousarray(band)
    shrink = band.shape[0] >= rows and band.shape[1] >= cols
    return cv2.resize(band, (cols, rows), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def camera_views(left: np.ndarray, front: np.ndarray, right: np.ndarray, cfg: CameraConfig) -> dict:
    """The model's camera inputs from three full frames (HxWx3 uint8 RGB each).

    Returns {'left': s x s x 3, 'front': f x f x 3, 'right': s x s x 3} uint8,
    with f = cfg.front_crop and s = cfg.side_crop.
    """
    return {
        "left": center_crop(left, cfg.side_resize, cfg.side_crop),
        "front": center_crop(front, cfg.front_resize, cfg.front_crop),
        "right": center_crop(right, cfg.side_resize, cfg.side_crop),
    }


def lidar_bev(points: np.ndarray, cfg: LidarConfig) -> np.ndarray:
    """Points (N, >=3) float [x, y, z, ...] in the ego frame -> BEV (2, rows, cols) float32 in [0, 1].

    Channel 0 counts points below `cfg.split_height`, channel 1 points from there up to
    `cfg.max_height`; points outside the area or below `cfg.min_height` are dropped.
    Non-finite points are dropped too (a LiDAR returns NaN for no echo on some drivers).
    """
    if points.ndim != 2 or points.shape[1] < 3:
        raise SensorError(f"lidar points of shape {points.shape}: expected (N, 3) or (N, 4)")
    rows, cols = cfg.grid
    x, y, z = (points[:, i].astype(np.float32, copy=False) for i in range(3))
    r = np.floor((cfg.x_max - x) / cfg.resolution)
    c = np.floor((cfg.y_max - y) / cfg.resolution)
    keep = (r >= 0) & (r < rows) & (c >= 0) & (c < cols) & (z >= cfg.min_height) & (z < cfg.max_height)
    above = (z[keep] >= cfg.split_height).astype(np.int64)
    flat = above * (rows * cols) + r[keep].astype(np.int64) * cols + c[keep].astype(np.int64)
    counts = np.bincount(flat, minlength=2 * rows * cols).astype(np.float32)
    np.minimum(counts, cfg.max_count, out=counts)
    counts /= cfg.max_count
    return counts.reshape(2, rows, cols)


def bev_cell_center(row: float, col: float, cfg: LidarConfig) -> tuple[float, float]:
    """Ego-frame (x, y) in metres of the centre of BEV cell (row, col)."""
    return cfg.x_max - (row + 0.5) * cfg.resolution, cfg.y_max - (col + 0.5) * cfg.resolution


def obstacle_mask(bev: np.ndarray, cfg: LidarConfig, min_points: int) -> np.ndarray:
    """(rows, cols) bool: the cells of a BEV (2, rows, cols) from `lidar_bev` with at least
    `min_points` points above the ground (channel 1)."""
    return bev[1] >= min(min_points, cfg.max_count) / cfg.max_count - 1e-6


def bev_obstacles(bev: np.ndarray, cfg: LidarConfig, min_points: int) -> np.ndarray:
    """The centres (N, 2) m in the ego frame of the `obstacle_mask` cells of a BEV."""
    rows, cols = np.nonzero(obstacle_mask(bev, cfg, min_points))
    return np.column_stack(bev_cell_center(rows, cols, cfg))


def static_obstacles(bev: np.ndarray | None, cfg: LidarConfig, min_points: int) -> np.ndarray | None:
    """The static obstacle points (N, 2) m in the ego frame that the controller takes from a
    BEV (2, rows, cols) from `lidar_bev` (`bev_obstacles`), or None without a BEV (a model
    that reads no LiDAR) or with `min_points` 0 (the tracks alone). The service's pipeline
    and `m2da-mcap controller`'s replay both call this, so that they agree."""
    if bev is None or min_points <= 0:
        return None
    return bev_obstacles(bev, cfg, min_points)
