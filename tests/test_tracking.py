import numpy as np
import pytest

from m2da.config import TrackerConfig
from m2da.tracking import AgentTracker

DT_NS = 50_000_000  # 20 Hz


def _to_ego(xy, pose):
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = np.asarray(xy) - pose[:2]
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])


def _crossing(steps=60, seed=0):
    """Ego drives at 4 m/s, heading 0.3 rad; agent A crosses its path at 3 m/s heading pi/2,
    agent B drives at 2 m/s heading 0.3 + pi, and they pass close to each other."""
    rng = np.random.default_rng(seed)
    ego_yaw = 0.3
    ego_v = 4.0 * np.array([np.cos(ego_yaw), np.sin(ego_yaw)])
    agents = {"A": (np.array([12.0, -4.0]), np.pi / 2, 3.0), "B": (np.array([14.0, 9.0]), ego_yaw + np.pi, 2.0)}
    frames = []
    for k in range(steps):
        t = k * DT_NS * 1e-9
        pose = np.array([*(ego_v * t), ego_yaw])
        rows, names = [], []
        for name, (p0, heading, speed) in agents.items():
            world = p0 + speed * t * np.array([np.cos(heading), np.sin(heading)])
            ego_xy = _to_ego(world, pose) + rng.normal(0, 0.1, 2)
            rows.append([*ego_xy, heading - ego_yaw, 4.5, 1.9, speed + rng.normal(0, 0.3)])
            names.append(name)
        frames.append((k * DT_NS, pose, np.array(rows), names, agents))
    return frames


def test_tracker_recovers_known_velocity_through_a_crossing():
    tracker = AgentTracker(TrackerConfig())
    first_ids = {}
    for stamp, pose, det, names, _ in _crossing():
        tracks = tracker.update(det, tuple(pose), stamp)
        for i, name in enumerate(names):
            if len(tracks):
                j = np.argmin(np.linalg.norm(tracks.boxes[:, :2] - det[i, :2], axis=1))
                first_ids.setdefault(name, tracks.ids[j])
                assert tracks.ids[j] == first_ids[name], f"identity switch on {name} at {stamp}"
    assert len(tracks) == 2
    agents = _crossing()[-1][4]
    c, s = np.cos(pose[2]), np.sin(pose[2])
    for name, (_, heading, speed) in agents.items():
        j = list(tracks.ids).index(first_ids[name])
        world_v = speed * np.array([np.cos(heading), np.sin(heading)])
        ego_axes_v = np.array([c * world_v[0] + s * world_v[1], -s * world_v[0] + c * world_v[1]])
        assert tracks.velocity[j] == pytest.approx(ego_axes_v, abs=0.3)
        future = _to_ego(agents[name][0] + speed * (stamp * 1e-9 + 1.0) * np.array([np.cos(heading),
                                                                                   np.sin(heading)]), pose)
        assert tracks.predicted[j, 1] == pytest.approx(future, abs=0.5)


def test_tracks_are_born_confirmed_and_die():
    cfg = TrackerConfig(min_hits=2, max_age=0.2)
    tracker = AgentTracker(cfg)
    det = np.array([[10.0, 0.0, 0.0, 4.5, 1.9, 0.0]])
    assert len(tracker.update(det, (0, 0, 0), 0)) == 0          # tentative
    assert len(tracker.update(det, (0, 0, 0), DT_NS)) == 1      # confirmed
    empty = np.zeros((0, 6))
    assert len(tracker.update(empty, (0, 0, 0), 2 * DT_NS)) == 1  # coasting
    assert tracker.update(empty, (0, 0, 0), 3 * DT_NS).missed[0] == pytest.approx(0.1)
    assert len(tracker.update(empty, (0, 0, 0), 8 * DT_NS)) == 0  # dead after max_age


def test_stamp_going_back_resets():
    tracker = AgentTracker(TrackerConfig(min_hits=1))
    det = np.array([[10.0, 0.0, 0.0, 4.5, 1.9, 0.0]])
    first = tracker.update(det, (0, 0, 0), 10 * DT_NS).ids[0]
    again = tracker.update(det, (0, 0, 0), 5 * DT_NS).ids[0]
    assert first == again == 1 and len(tracker.tracks) == 1


def test_bad_detections_are_rejected():
    with pytest.raises(ValueError, match=r"shape \(2, 3\)"):
        AgentTracker(TrackerConfig()).update(np.zeros((2, 3)), (0, 0, 0), 0)


def test_odometry_follows_a_circle_from_speed_and_compass_and_starts_over_when_time_goes_back():
    from m2da.odometry import Odometry

    odometry, radius, speed = Odometry(), 10.0, 5.0  # a quarter circle left in pi s
    for k in range(int(np.pi * radius / 2 / speed / 0.05) + 1):
        t = k * 0.05
        pose = odometry.step(speed, speed * t / radius, k * DT_NS)
    true = (radius * np.sin(speed * t / radius), radius * (1 - np.cos(speed * t / radius)))
    assert pose[:2] == pytest.approx(true, abs=0.02) and pose[2] == pytest.approx(speed * t / radius)
    assert odometry.step(speed, 0.3, 0) == (0.0, 0.0, 0.3)


def test_a_wider_velocity_prior_catches_up_sooner_with_a_car_from_clusters_without_speed():
    """LiDAR clusters carry no speed, so a new track starts at rest: the tracked speed of a car
    at 7 m/s after the 5 clusters a LiDAR track needs to be output (`LIDAR_TRACKING`'s
    min_hits) is near it with `velocity_noise` 8 m/s, and half of it with the default 2."""
    rng = np.random.default_rng(1)
    centres = [[8.0 + 7.0 * k * DT_NS * 1e-9 + rng.normal(0, 0.1), 3.0 + rng.normal(0, 0.1)] for k in range(5)]
    speeds = {}
    for noise in (2.0, 8.0):
        tracker = AgentTracker(TrackerConfig(min_hits=1, gate=1.0, velocity_noise=noise))
        for k, xy in enumerate(centres):
            tracks = tracker.update(np.array([[*xy, 0.0, 4.5, 1.9, 0.0]]), (0.0, 0.0, 0.0), k * DT_NS)
        speeds[noise] = float(np.hypot(*tracks.velocity[0]))
    assert speeds[8.0] == pytest.approx(7.0, abs=1.0)
    assert speeds[2.0] < 4.0
