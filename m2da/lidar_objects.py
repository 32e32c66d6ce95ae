"""Agents from the LiDAR alone: clusters of its obstacle cells as boxes for the tracker.

A checkpoint whose object map detects nothing (the shipped `lite`, see its card) leaves the
tracker without detections, so the safety program sees a walker only as the cells it fills
now, with no velocity. With `tracker.detections` 'lidar', the pipeline gives the tracker
these clusters instead: the cells with at least `min_points` (and at least one) points
above the ground, the controller's static cells (`preprocess.obstacle_mask`), joined where
they lie within `cluster_gap` m, each the least-area rectangle round its cells. Clusters of
fewer than `cluster_min_cells` cells (a flickering edge) or longer than `cluster_max_size`
m (buildings, walls, hedges, rows of parked cars) are left out, and so are those the BEV's
border cuts: what the ego passes slides out over its rear edge, so that the part still in
it seems to move on at half the ego's speed (`long10` route 9, 229 s). Each cluster's score is the
share of its cells seen free lately (`m2da.free_space`). The tracker gives the clusters a
velocity over frames; `AgentTracker` outputs only those that move and moved in.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy import ndimage

from .config import LidarConfig, TrackerConfig
from .preprocess import bev_cell_center, obstacle_mask


def lidar_detections(bev: np.ndarray, lidar: LidarConfig, tracker: TrackerConfig, min_points: int,
                     free_age: np.ndarray) -> np.ndarray:
    """BEV (2, rows, cols) from `lidar_bev` and free_age (rows, cols) s from `FreeSpace.update`
    -> detections (N, 7) [x, y, yaw, length, width, speed, score] in the ego frame (m, rad):
    speed 0, as a cluster has none; score the fraction of its cells seen free lately."""
    occupied = obstacle_mask(bev, lidar, max(min_points, 1))
    if not occupied.any():
        return np.zeros((0, 7), np.float32)
    reach = max(int(np.ceil(tracker.cluster_gap / lidar.resolution)) - 1, 0)  # cells apart that still join
    joined = ndimage.binary_dilation(occupied, np.ones((2 * reach + 1,) * 2, bool)) if reach else occupied
    labels, count = ndimage.label(joined, np.ones((3, 3), bool))
    rows, cols = np.nonzero(occupied)
    label = labels[rows, cols] - 1
    x, y = bev_cell_center(rows, cols, lidar)
    n = np.bincount(label, minlength=count).astype(float)
    boxes = _rectangles(np.column_stack([x, y]).astype(np.float32), label, count)
    boxes[:, 3:] += lidar.resolution  # from cell centres to the cells' outer edges
    edge = np.zeros(count, bool)  # cut by the BEV's border: its centre slides as the border crosses it
    edge[label[(rows == 0) | (rows == occupied.shape[0] - 1) | (cols == 0) | (cols == occupied.shape[1] - 1)]] = True
    keep = (n >= tracker.cluster_min_cells) & (boxes[:, 3] <= tracker.cluster_max_size) & ~edge
    seen_free = np.bincount(label, np.isfinite(free_age[rows, cols]), count) / n
    return np.column_stack([boxes[keep], np.zeros(int(keep.sum())), seen_free[keep]]).astype(np.float32)


def _rectangles(xy: np.ndarray, label: np.ndarray, count: int) -> np.ndarray:
    """Cell centres (N, 2) m with their cluster labels -> per cluster the least-area rectangle
    round them (count, 5) [x, y, yaw, length, width], yaw along the longer side. A car seen
    at a corner fills an L of cells, whose principal axis would run aslant between its sides."""
    order = np.argsort(label, kind="stable")
    ends = np.cumsum(np.bincount(label, minlength=count))
    boxes = np.zeros((count, 5))
    for k, cells in enumerate(np.split(xy[order], ends[:-1])):
        (cx, cy), (a, b), angle = cv2.minAreaRect(cells)
        yaw = np.radians(angle) + (np.pi / 2 if b > a else 0.0)
        boxes[k] = cx, cy, math.remainder(yaw, math.pi), max(a, b), min(a, b)
    return boxes
