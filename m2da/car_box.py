"""A whole car's box from the part of it a LiDAR cluster holds (`m2da.lidar_objects`).

Far off, the LiDAR sees a car's near faces only, and more of it as it comes closer: the
centre of its cluster slides toward the car's far end, so a tracker on cluster centres
takes a car coming up from behind for slower than it is (`long10` route 9, 233 s: the
cluster's centre 2.4 m ahead of the car's at 28 m, 0.2 m at 17 m). Given the car's heading,
the faces nearest the sensor are where the car is: its box keeps them and grows away from
the sensor to at least a car's length and width.
"""

from __future__ import annotations

import numpy as np

from .geometry import box_corners, heading_vector


def car_box(cluster: np.ndarray, heading: float, sensor: np.ndarray, length: float, width: float) -> np.ndarray:
    """cluster (5,) [x, y, yaw, length, width], the rectangle round a cluster's cells; the
    car's heading (rad) and the sensor's position (2,), all in one frame (m) -> the car's box
    (5,) [x, y, heading, length, width]: along the heading and across it, the cluster's
    extent, grown to `length` and `width` m on the side away from the sensor."""
    along = heading_vector(heading)
    axes = np.stack([along, [-along[1], along[0]]])  # (2, 2) rows: along, across
    extent = box_corners(cluster)[0] @ axes.T  # (4, 2) the corners' coordinates on the axes
    low, high = extent.min(0), extent.max(0)
    size = np.array([length, width])
    seen_near_low = np.abs(low - sensor @ axes.T) <= np.abs(high - sensor @ axes.T)
    short = high - low < size
    high = np.where(short & seen_near_low, low + size, high)
    low = np.where(short & ~seen_near_low, high - size, low)
    centre = (low + high) / 2 @ axes
    return np.array([centre[0], centre[1], heading, *(high - low)])
