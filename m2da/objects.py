"""The 20x20x7 object map: encode agents into it (training targets) and decode it into boxes.

Numpy only; the simulator uses `encode` for labels, the pipeline `decode` for perception.
An agent row is (x, y, yaw, length, width, speed): ego frame, metres, radians, m/s,
speed along the heading. Decoded detections add a seventh column, the score.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import maximum_filter

from .config import ObjectMapConfig
from .geometry import wrap_angle

AGENT_COLUMNS = ("x", "y", "yaw", "length", "width", "speed")
DETECTION_COLUMNS = (*AGENT_COLUMNS, "score")


def cell_centers(cfg: ObjectMapConfig) -> tuple[np.ndarray, np.ndarray]:
    """Ego-frame x (per row) and y (per column) of the cell centres, each (G,)."""
    idx = np.arange(cfg.grid) + 0.5
    return cfg.x_max - idx * cfg.cell, cfg.y_max - idx * cfg.cell


def encode(agents: np.ndarray, cfg: ObjectMapConfig) -> np.ndarray:
    """Agents (N, 6) -> object map (G, G, 7) float32.

    Each agent marks the cell holding its centre; where two share a cell, the one nearer
    the cell centre is kept. Agents outside the grid are left out.
    """
    agents = np.asarray(agents, dtype=np.float32).reshape(-1, len(AGENT_COLUMNS))
    out = np.zeros((cfg.grid, cfg.grid, 7), dtype=np.float32)
    rows = np.floor((cfg.x_max - agents[:, 0]) / cfg.cell).astype(int)
    cols = np.floor((cfg.y_max - agents[:, 1]) / cfg.cell).astype(int)
    inside = (rows >= 0) & (rows < cfg.grid) & (cols >= 0) & (cols < cfg.grid)
    xs, ys = cell_centers(cfg)
    best = np.full((cfg.grid, cfg.grid), np.inf)
    for (x, y, yaw, length, width, speed), r, c in zip(agents[inside], rows[inside], cols[inside]):
        dx, dy = x - xs[r], y - ys[c]
        dist = np.hypot(dx, dy)
        if dist < best[r, c]:
            best[r, c] = dist
            out[r, c] = (1.0, dx, dy, wrap_angle(yaw), length, width, speed)
    return out


def decode(object_map: np.ndarray, cfg: ObjectMapConfig, threshold: float | None = None) -> np.ndarray:
    """Object map (G, G, 7) with channel 0 a probability -> detections (N, 7), score descending.

    A detection is a cell whose probability is at least `threshold` (cfg.threshold by
    default) and the maximum of its 3x3 neighbourhood, so one agent yields one box.
    """
    object_map = np.asarray(object_map, dtype=np.float32)
    if object_map.shape != (cfg.grid, cfg.grid, 7):
        raise ValueError(f"object map of shape {object_map.shape}: expected ({cfg.grid}, {cfg.grid}, 7)")
    threshold = cfg.threshold if threshold is None else threshold
    prob = object_map[..., 0]
    peaks = (prob >= threshold) & (prob == maximum_filter(prob, size=3, mode="constant", cval=-1.0))
    rows, cols = np.nonzero(peaks)
    xs, ys = cell_centers(cfg)
    cells = object_map[rows, cols]
    det = np.stack([xs[rows] + cells[:, 1], ys[cols] + cells[:, 2], wrap_angle(cells[:, 3]),
                    np.abs(cells[:, 4]), np.abs(cells[:, 5]), cells[:, 6], cells[:, 0]], axis=1)
    return det[np.argsort(-det[:, 6], kind="stable")].astype(np.float32)


