import dataclasses
import math

import numpy as np
import pytest

from m2da.config import LidarConfig, TrackerConfig
from m2da.lidar_objects import lidar_detections
from m2da.preprocess import lidar_bev
from m2da.tracking import AgentTracker

LIDAR = LidarConfig(resolution=0.25)
LIDAR_TRACKER = TrackerConfig(detections="lidar", gate=1.0, max_age=0.3, cluster_max_size=6.0)
DT_NS = 50_000_000  # 20 Hz, the simulator's frame rate


def _box_points(x, y, yaw, length, width, step=0.1):
    """Points (N, 4) on a box's outline, 0.5-1.5 m up, ego frame."""
    u = np.arange(-length / 2, length / 2 + 1e-9, step)
    v = np.arange(-width / 2, width / 2 + 1e-9, step)
    outline = np.vstack([np.column_stack([u, np.full_like(u, s * width / 2)]) for s in (-1, 1)]
                        + [np.column_stack([np.full_like(v, s * length / 2), v]) for s in (-1, 1)])
    c, s = np.cos(yaw), np.sin(yaw)
    xy = outline @ np.array([[c, s], [-s, c]]) + (x, y)
    return np.vstack([np.column_stack([xy, np.full(len(xy), z), np.zeros(len(xy))]) for z in (0.5, 1.0, 1.5)])


def _detections(*point_sets, cfg=LIDAR_TRACKER):
    """Clusters with every cell seen free a moment ago (score 1)."""
    return lidar_detections(lidar_bev(np.vstack(point_sets).astype(np.float32), LIDAR), LIDAR, cfg, 2,
                            np.zeros(LIDAR.grid))


def test_clusters_of_obstacle_cells_become_boxes_and_walls_specks_and_cut_ones_are_left_out():
    walker = _box_points(8.0, 2.0, 0.0, 0.5, 0.5)
    car = _box_points(14.0, -5.0, np.radians(30), 4.5, 1.8)
    wall = _box_points(10.0, 12.0, 0.0, 12.0, 0.3)  # longer than cluster_max_size
    speck = np.array([[20.1, -10.1, 1.0, 0.0]] * 5)  # one cell: a flickering edge
    passed = _box_points(-3.9, 5.0, 0.0, 1.0, 0.5)  # cut by the BEV's rear border
    ground = np.column_stack([np.random.default_rng(0).uniform(0, 25, (500, 2)), np.zeros((500, 2))])
    det = _detections(walker, car, wall, speck, passed, ground)
    assert det.shape == (2, 7)
    walker_box, car_box = sorted(det, key=lambda d: d[0])
    assert walker_box[:2] == pytest.approx((8.0, 2.0), abs=0.2) and walker_box[3] < 1.0
    assert car_box[:2] == pytest.approx((14.0, -5.0), abs=0.3)
    assert 4.3 < car_box[3] < 5.3 and 1.5 < car_box[4] < 2.6  # its cells, 0.25 m squares, stick out aslant
    assert np.degrees(car_box[2]) % 180 == pytest.approx(30, abs=5)  # along its longer side
    assert np.all(det[:, 5] == 0) and np.all(det[:, 6] == 1)  # no speed of its own; all seen free
    small = dataclasses.replace(LIDAR_TRACKER, cluster_max_size=2.0)  # walkers and bicycles alone
    assert len(_detections(walker, car, cfg=small)) == 1
    assert _detections(ground).shape == (0, 7)


def test_a_car_seen_at_its_corner_gets_a_box_along_its_sides():
    """An L of cells, the rear face and the near side: the principal axis would run aslant."""
    side = np.arange(0.0, 4.5, 0.05)
    rear = np.arange(0.0, 1.8, 0.05)
    outline = np.vstack([np.column_stack([10.0 + side, np.full_like(side, 3.0)]),
                         np.column_stack([np.full_like(rear, 10.0), 3.0 + rear])])
    points = np.vstack([np.column_stack([outline, np.full(len(outline), z), np.zeros(len(outline))])
                        for z in (0.5, 1.0)])
    (box,) = _detections(points)
    assert math.remainder(box[2], math.pi) == pytest.approx(0.0, abs=0.05)
    assert box[3] == pytest.approx(4.5, abs=0.3) and box[4] == pytest.approx(1.8, abs=0.3)
    assert box[:2] == pytest.approx((12.25, 3.9), abs=0.2)


def test_a_walker_crossing_ahead_is_tracked_with_its_velocity_and_a_post_is_not_output():
    """The ego drives on at 3 m/s past a post while a walker crosses its road at 1.4 m/s."""
    tracker = AgentTracker(LIDAR_TRACKER)
    for k in range(30):
        t = k * DT_NS * 1e-9
        ego_x = 3.0 * t
        walker = _box_points(12.0 - ego_x, -4.0 + 1.4 * t, 0.0, 0.5, 0.5)
        post = _box_points(9.0 - ego_x, 3.0, 0.0, 0.3, 0.3)
        tracks = tracker.update(_detections(walker, post), (ego_x, 0.0, 0.0), k * DT_NS)
    assert len(tracks) == 1  # the post stands: it is the controller's static cells, not a track
    assert tracks.boxes[0, :2] == pytest.approx((12.0 - ego_x, -4.0 + 1.4 * t), abs=0.3)
    assert tracks.velocity[0] == pytest.approx((0.0, 1.4), abs=0.3)  # over ground, in ego axes
    assert tracks.predicted[0, -1, 1] == pytest.approx(tracks.boxes[0, 1] + 1.4, abs=0.4)  # 1 s ahead


def test_the_object_map_s_tracks_are_output_standing_too():
    tracker = AgentTracker(TrackerConfig())
    parked = np.array([[10.0, 3.0, 0.0, 4.5, 1.8, 0.0, 0.95]])
    for k in range(3):
        tracks = tracker.update(parked, (0.0, 0.0, 0.0), k * DT_NS)
    assert len(tracks) == 1


def test_what_keeps_pace_with_the_ego_is_not_output_and_a_walker_is_once_the_ego_stands():
    """The edge of the LiDAR's blind zone slides along a low object beside the car at the
    car's own speed; a walker going along beside it at that speed is dropped too."""
    tracker = AgentTracker(LIDAR_TRACKER)
    for k in range(20):
        ego_x = 1.5 * k * DT_NS * 1e-9
        tracks = tracker.update(_detections(_box_points(2.2, -1.5, 0.0, 0.6, 0.4)), (ego_x, 0.0, 0.0), k * DT_NS)
    assert len(tracks) == 0
    for k in range(20, 40):  # the ego stands; the thing goes on at 1.5 m/s
        t = (k - 20) * DT_NS * 1e-9
        tracks = tracker.update(_detections(_box_points(2.2 + 1.5 * t, -1.5, 0.0, 0.6, 0.4)), (ego_x, 0.0, 0.0),
                                k * DT_NS)
    assert len(tracks) == 1 and tracks.velocity[0] == pytest.approx((1.5, 0.0), abs=0.3)
