"""Agent tracking with filterpy: constant-velocity Kalman filters in a ground frame.

Detections arrive in the ego frame (`m2da.objects.decode`, `m2da.lidar_objects`); the
tracker moves them into a frame fixed to the ground with the ego pose it is given (the
pipeline's dead reckoning, `m2da.odometry`), so a parked car stays still while the ego
drives by. Tracks
are matched by gated assignment (scipy's Hungarian solver), born from unmatched
detections, confirmed after `min_hits`, and dropped after `max_age` seconds unseen.
Output is in the current ego frame, with positions predicted `horizons` seconds ahead.
This replaces the paper's sliding-window speed estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment

from .car_box import car_box
from .config import TrackerConfig
from .geometry import wrap_angle


@dataclass
class Tracks:
    """Confirmed tracks in the ego frame at the last update (N tracks, H horizons).

    ids (N,) int; boxes (N, 5) [x, y, yaw, length, width]; velocity (N, 2) m/s over ground,
    in ego axes; predicted (N, H, 2) centre positions at each horizon; missed (N,) seconds
    since last detected (0 when detected in this frame).
    """

    ids: np.ndarray
    boxes: np.ndarray
    velocity: np.ndarray
    predicted: np.ndarray
    missed: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)

    def predicted_boxes(self) -> np.ndarray:
        """Boxes (H, N, 5) moved to their position at each horizon, same yaw and size."""
        boxes = np.repeat(self.boxes[None], self.predicted.shape[1], axis=0)
        boxes[:, :, :2] = self.predicted.transpose(1, 0, 2)
        return boxes


class _Track:
    def __init__(self, tid: int, xy: np.ndarray, velocity: np.ndarray, shape: np.ndarray, moved_in: bool,
                 stamp: int, cfg: TrackerConfig):
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x = np.array([xy[0], xy[1], velocity[0], velocity[1]], dtype=float)
        kf.H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
        kf.R = np.eye(2) * cfg.position_noise ** 2
        kf.P = np.diag([cfg.position_noise ** 2] * 2 + [cfg.velocity_noise ** 2] * 2)
        self.kf, self.id, self.shape, self.hits, self.last_seen = kf, tid, shape, 1, stamp
        self.evidence = [stamp] if moved_in else []  # stamps (ns) of hits whose LiDAR cluster filled
        # cells seen free lately (`m2da.free_space`), the last `free_memory` s of them
        self.moved_in = False  # whether `evidence_hits` of them came within `free_memory` s once
        self.car = False  # whether a cluster longer than a car is wide came (`CAR_CLUSTER`)
        self.whole = False  # whether its clusters are taken for a whole car's box (`m2da.car_box`)
        self.offset = np.zeros(2)  # m, world: then that box's centre less the cluster's

    def predict(self, dt: float, cfg: TrackerConfig) -> None:
        self.kf.F = np.array([[1.0, 0, dt, 0], [0, 1.0, 0, dt], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])
        self.kf.Q = Q_discrete_white_noise(dim=2, dt=dt, var=cfg.acceleration_noise ** 2, block_size=2,
                                           order_by_dim=False)
        self.kf.predict()


CAR_CLUSTER = 2.5  # m: a LiDAR cluster longer than this (and any car is wide) is part of a car


class AgentTracker:
    """update(detections, ego_pose, stamp_ns) -> Tracks. One tracker per vehicle."""

    def __init__(self, cfg: TrackerConfig):
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self.tracks: list[_Track] = []
        self.stamp: int | None = None
        self.origin: np.ndarray | None = None  # the ego's world position at the last update
        self.ego_velocity = np.zeros(2)  # m/s over ground, world axes, from the last two poses
        self.next_id = 1

    def update(self, detections: np.ndarray, ego_pose: tuple[float, float, float], stamp: int) -> Tracks:
        """detections (N, >=6) [x, y, yaw, length, width, speed, ...] in the ego frame;
        ego_pose (x, y, yaw) in a frame fixed to the ground (the pipeline gives its dead
        reckoning, `m2da.odometry`); stamp in integer nanoseconds.

        A stamp that does not advance (a replay restarting, a vehicle reappearing) resets
        the tracker, since no velocity can be carried across it.
        """
        cfg = self.cfg
        if self.stamp is not None and stamp <= self.stamp:
            self.reset()
        dt = 0.0 if self.stamp is None else (stamp - self.stamp) * 1e-9
        self.stamp = stamp
        origin = np.array(ego_pose[:2], dtype=float)
        self.ego_velocity = (origin - self.origin) / dt if dt > 0 else np.zeros(2)
        self.origin = origin
        detections = np.asarray(detections, dtype=float)
        if detections.size == 0:
            detections = np.zeros((0, 6))
        if detections.ndim != 2 or detections.shape[1] < 6:
            raise ValueError(f"detections of shape {detections.shape}: expected (N, 6) or (N, 7)")
        c, s = np.cos(ego_pose[2]), np.sin(ego_pose[2])
        rot = np.array([[c, -s], [s, c]])
        world_xy = detections[:, :2] @ rot.T + origin
        world_vel = np.stack([np.cos(detections[:, 2]), np.sin(detections[:, 2])], 1) * detections[:, 5:6] @ rot.T
        shapes = np.column_stack([detections[:, 2] + ego_pose[2], detections[:, 3], detections[:, 4]])
        moved_in = detections[:, 6] >= cfg.free_fraction if detections.shape[1] > 6 else np.ones(len(detections), bool)

        if dt > 0:
            for track in self.tracks:
                track.predict(dt, cfg)
        matched = set()
        if self.tracks and len(detections):
            predicted = np.array([t.kf.x[:2] - t.offset for t in self.tracks])  # where its cluster's centre goes
            cost = np.linalg.norm(predicted[:, None] - world_xy[None], axis=2)
            for ti, di in zip(*linear_sum_assignment(cost)):
                if cost[ti, di] <= cfg.gate:
                    track = self.tracks[ti]
                    track.shape = shapes[di]
                    track.kf.update(world_xy[di] + self._whole_car(track, world_xy[di], origin))
                    track.last_seen = stamp
                    track.hits += 1
                    if moved_in[di]:
                        track.evidence.append(stamp)
                    matched.add(di)
        for di in range(len(detections)):
            if di not in matched:
                self.tracks.append(_Track(self.next_id, world_xy[di], world_vel[di], shapes[di], moved_in[di],
                                          stamp, cfg))
                self.next_id += 1
        self.tracks = [t for t in self.tracks if (stamp - t.last_seen) * 1e-9 <= cfg.max_age]
        for track in self.tracks:
            track.evidence = [e for e in track.evidence if (stamp - e) * 1e-9 <= cfg.free_memory]
            track.moved_in |= len(track.evidence) >= cfg.evidence_hits
        return self._output(rot, origin, ego_pose[2], stamp)

    def _whole_car(self, track: _Track, centre: np.ndarray, sensor: np.ndarray) -> np.ndarray:
        """The offset (2,) m from a matched cluster's centre (world) to its car's, with
        `car_length` set and the track a moving car (`m2da.car_box`); the track's shape
        becomes the car's box. Where that starts or stops, the filter's position moves by the
        change, so that its velocity does not take the step."""
        cfg = self.cfg
        track.car |= cfg.detections == "lidar" and cfg.car_length > 0 and track.shape[1] > CAR_CLUSTER
        velocity = track.kf.x[2:]
        whole = track.car and np.hypot(*velocity) >= cfg.moving_speed
        offset = np.zeros(2)
        if whole:
            heading = float(np.arctan2(velocity[1], velocity[0]))
            box = car_box(np.array([*centre, *track.shape]), heading, sensor, cfg.car_length, cfg.car_width)
            offset, track.shape = box[:2] - centre, box[2:]
        if whole != track.whole:
            track.kf.x[:2] += offset - track.offset
            track.whole = whole
        track.offset = offset
        return offset

    def _shown(self, track: _Track) -> bool:
        """Whether a confirmed track is output: every object map track; a LiDAR track only if
        its clusters once filled cells seen free in `evidence_hits` frames within `free_memory`
        seconds (`m2da.free_space`: a parked car's side coming into view does not) and it
        moves, both over the ground and against the ego. Once is enough: a walker crossing
        close before a standing car fills cells nearer than the LiDAR's nearest ground return
        (4.7 m), which it never sees free. What keeps pace with the ego is, in the LiDAR,
        most often the edge of the blind zone beside the car sliding along a low object (the
        lowest beam, -25 degrees from 2.2 m up, reaches 1 m only 2.6 m out; `long10` route 8,
        92 s); a car beside it at its speed would not cross its path."""
        cfg = self.cfg
        if cfg.detections != "lidar":
            return True
        velocity = track.kf.x[2:]
        return (track.moved_in and np.hypot(*velocity) >= cfg.moving_speed
                and np.hypot(*(velocity - self.ego_velocity)) >= cfg.moving_speed)

    def _output(self, rot: np.ndarray, origin: np.ndarray, ego_yaw: float, stamp: int) -> Tracks:
        live = [t for t in self.tracks if t.hits >= self.cfg.min_hits and self._shown(t)]
        n, h = len(live), len(self.cfg.horizons)
        if n == 0:
            return Tracks(np.zeros(0, int), np.zeros((0, 5)), np.zeros((0, 2)), np.zeros((0, h, 2)), np.zeros(0))
        state = np.array([t.kf.x for t in live])
        shape = np.array([t.shape for t in live])
        to_ego = lambda xy: (xy - origin) @ rot  # noqa: E731  world -> ego, row vectors
        xy = to_ego(state[:, :2])
        vel = state[:, 2:] @ rot
        horizons = np.array(self.cfg.horizons)
        future = to_ego((state[:, None, :2] + horizons[None, :, None] * state[:, None, 2:]).reshape(-1, 2))
        yaw = wrap_angle(shape[:, 0] - ego_yaw)
        return Tracks(ids=np.array([t.id for t in live]),
                      boxes=np.column_stack([xy, yaw, shape[:, 1], shape[:, 2]]),
                      velocity=vel, predicted=future.reshape(n, h, 2),
                      missed=np.array([(stamp - t.last_seen) * 1e-9 for t in live]))
