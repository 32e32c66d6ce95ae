"""How well the service's tracked agents match the truth, frame by frame.

Each frame, the truth is every vehicle and pedestrian inside the object map's area (0-20 m
ahead, 10 m either side, ego frame). Tracks and truth are matched one to one by centre
distance (Hungarian, gated at GATE_M). Reported: mean and p90 position error (m), mean
velocity error (m/s), identity switches (a true actor matched to another track id than at
its previous match), and the counts of matches, missed actors and unmatched tracks: those
inside the area that match no actor (one outside it may still match an actor inside by the
gate, but no actor outside it is truth, so an unmatched one there says nothing; LiDAR tracks
reach 28 m ahead and 16 m to either side).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

GATE_M = 3.0
AREA = ((0.0, 20.0), (-10.0, 10.0))  # x, y ranges (m) of the object map


def in_area(boxes: np.ndarray) -> np.ndarray:
    """(N,) bool: whether each box's (N, >=2) centre lies in AREA (ego frame)."""
    (x0, x1), (y0, y1) = AREA
    return (boxes[:, 0] >= x0) & (boxes[:, 0] <= x1) & (boxes[:, 1] >= y0) & (boxes[:, 1] <= y1)


class TrackingEval:
    def __init__(self):
        self.position_errors: list[float] = []
        self.velocity_errors: list[float] = []
        self.last_track: dict[int, int] = {}
        self.switches = self.missed = self.false_tracks = self.frames = 0

    def update(self, agents, truth: dict) -> None:
        """agents: the frame's decoded `objects` (client.foxglove.Agents); truth: sensors.truth()."""
        boxes, kinds = truth["boxes"], truth["kinds"]
        inside = np.array([k in ("vehicle", "pedestrian") for k in kinds], bool) if len(kinds) else np.zeros(0, bool)
        if len(boxes):
            inside &= in_area(boxes)
        true_xy, true_v, true_ids = boxes[inside, :2], truth["velocity"][inside], np.asarray(truth["ids"])[inside]
        tracks = np.asarray(agents.tracks, float).reshape(-1, 5)
        self.frames += 1
        if len(true_xy) and len(tracks):
            cost = np.linalg.norm(true_xy[:, None] - tracks[None, :, :2], axis=2)
            rows, cols = linear_sum_assignment(cost)
            keep = cost[rows, cols] <= GATE_M
            rows, cols = rows[keep], cols[keep]
        else:
            rows = cols = np.zeros(0, int)
        for r, c in zip(rows, cols):
            self.position_errors.append(float(np.linalg.norm(true_xy[r] - tracks[c, :2])))
            self.velocity_errors.append(float(np.linalg.norm(true_v[r] - agents.velocity[c])))
            actor, track = int(true_ids[r]), int(agents.track_ids[c])
            if actor in self.last_track and self.last_track[actor] != track:
                self.switches += 1
            self.last_track[actor] = track
        self.missed += len(true_xy) - len(rows)
        inside_tracks = in_area(tracks)
        inside_tracks[cols] = False
        self.false_tracks += int(inside_tracks.sum())

    def summary(self) -> dict:
        pos, vel = np.array(self.position_errors), np.array(self.velocity_errors)
        return {"frames": self.frames, "matches": len(pos), "missed_actors": self.missed,
                "unmatched_tracks": self.false_tracks, "identity_switches": self.switches,
                "position_error_mean_m": float(pos.mean()) if len(pos) else None,
                "position_error_p90_m": float(np.percentile(pos, 90)) if len(pos) else None,
                "velocity_error_mean_mps": float(vel.mean()) if len(vel) else None}
