"""Oriented boxes in the plane (numpy only): [x, y, yaw, length, width] rows, metres and radians;
angles wrapped to one turn; headings as unit vectors."""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(angle):
    """An angle (rad, float or array) wrapped to [-pi, pi); a float stays a float."""
    if isinstance(angle, (int, float)):
        return (angle + math.pi) % (2 * math.pi) - math.pi
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def heading_vector(heading: float) -> np.ndarray:
    """(2,) the unit vector of `heading` (rad, counter-clockwise from +x)."""
    return np.array([math.cos(heading), math.sin(heading)])


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Separating-axis test of oriented boxes a (S, 5) against b (N, 5) [x, y, yaw, length, width] -> (S, N) bool.

    Touching counts as overlap. Each box contributes its two axes; the boxes are apart
    when on some axis the centre distance exceeds the sum of projected half-extents.
    """
    def axes(boxes):  # (K, 2, 2): unit length axis, unit width axis
        c, s = np.cos(boxes[:, 2]), np.sin(boxes[:, 2])
        return np.stack([np.stack([c, s], 1), np.stack([-s, c], 1)], 1)

    ax_a, ax_b = axes(a), axes(b)
    test = np.concatenate(np.broadcast_arrays(ax_a[:, None], ax_b[None]), axis=2)  # (S, N, 4, 2)
    dist = np.abs(np.einsum("snk,snak->sna", b[None, :, :2] - a[:, None, :2], test))
    rad_a = (np.abs(np.einsum("snak,sjk->snaj", test, ax_a)) * (a[:, None, None, 3:5] / 2)).sum(3)
    rad_b = (np.abs(np.einsum("snak,njk->snaj", test, ax_b)) * (b[None, :, None, 3:5] / 2)).sum(3)
    return np.all(dist <= rad_a + rad_b, axis=2)


def _outside(points: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How far points (N, 2) lie outside boxes (M, 5) along and across each box -> two (M, N) m,
    negative within its extent."""
    d = np.asarray(points, dtype=float).reshape(-1, 2)[None] - boxes[:, None, :2]  # (M, N, 2)
    c, s = np.cos(boxes[:, 2:3]), np.sin(boxes[:, 2:3])
    along, across = d[..., 0] * c + d[..., 1] * s, d[..., 1] * c - d[..., 0] * s
    return np.abs(along) - boxes[:, 3:4] / 2, np.abs(across) - boxes[:, 4:5] / 2


def point_box_gap(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """How far points (N, 2) lie outside boxes (M, 5), along or across each box, whichever is
    more -> (M, N) m: at most 0 inside or on the edge."""
    return np.maximum(*_outside(points, boxes))


def point_box_distance(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """The distance from points (N, 2) to boxes (M, 5) -> (M, N) m: 0 inside or on the edge."""
    along, across = _outside(points, boxes)
    return np.hypot(np.maximum(along, 0.0), np.maximum(across, 0.0))


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """Boxes (N, 5) -> corners (N, 4, 2), counter-clockwise from front-left."""
    boxes = np.asarray(boxes, dtype=float).reshape(-1, 5)
    c, s = np.cos(boxes[:, 2]), np.sin(boxes[:, 2])
    hl, hw = boxes[:, 3] / 2, boxes[:, 4] / 2
    local = np.stack([np.stack([hl, hw], 1), np.stack([-hl, hw], 1), np.stack([-hl, -hw], 1),
                      np.stack([hl, -hw], 1)], 1)  # (N, 4, 2)
    rot = np.stack([np.stack([c, -s], 1), np.stack([s, c], 1)], 1)  # (N, 2, 2)
    return np.einsum("nij,nkj->nki", rot, local) + boxes[:, None, :2]


def to_frame(xy: np.ndarray, x: float, y: float, yaw: float) -> np.ndarray:
    """World points (N, 2) -> the frame of a pose (x, y, yaw) (x forward, y left), (N, 2) m."""
    c, s = math.cos(yaw), math.sin(yaw)
    d = np.asarray(xy, dtype=float).reshape(-1, 2) - [x, y]
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
