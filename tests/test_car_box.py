import numpy as np
import pytest

from m2da.car_box import car_box
from m2da.config import TrackerConfig
from m2da.tracking import AgentTracker

DT_NS = 50_000_000  # 20 Hz


def test_a_car_from_behind_grows_back_from_its_front_face():
    """Sensor at the origin; a car heading +x at (-20, -3), 4.5 m long: only its front metre is seen."""
    front = np.array([-18.25, -3.0, 0.0, 1.0, 1.9])
    assert car_box(front, 0.0, np.zeros(2), 4.5, 1.9) == pytest.approx([-20.0, -3.0, 0.0, 4.5, 1.9])


def test_a_crossing_car_grows_away_from_its_near_side():
    """A car heading +y at (10, 0) shows its near side, a 0.5 m deep strip at x 9.05-9.55."""
    side = np.array([9.3, 0.0, np.pi / 2, 4.5, 0.5])
    box = car_box(side, np.pi / 2, np.zeros(2), 4.5, 1.9)
    assert box == pytest.approx([10.0, 0.0, np.pi / 2, 4.5, 1.9])


def test_a_cluster_longer_than_a_car_keeps_its_length():
    truck = np.array([15.0, 2.0, 0.0, 8.0, 2.4])
    assert car_box(truck, 0.0, np.zeros(2), 4.5, 1.9) == pytest.approx(truck)


def test_tracking_whole_cars_takes_the_speed_of_one_coming_up_from_behind():
    """The ego stands; a car at 8 m/s comes up from behind along y = -3. Of it the LiDAR sees
    its front, 2.6 m growing to the whole 4.5 m in 1 s, so the cluster's centre moves at 7.05
    m/s. Tracked as a whole car (`car_length`), its speed is the car's."""
    speeds = {}
    for length in (0.0, 4.5):
        tracker = AgentTracker(TrackerConfig(detections="lidar", min_hits=1, gate=1.0, car_length=length,
                                             velocity_noise=8.0))
        for k in range(20):  # up to 0.95 s, while more of it comes into view
            t = k * DT_NS * 1e-9
            seen = min(2.6 + 1.9 * t, 4.5)
            centre = -25.0 + 8.0 * t + 2.25 - seen / 2
            tracks = tracker.update(np.array([[centre, -3.0, 0.0, seen, 1.9, 0.0]]), (0.0, 0.0, 0.0), k * DT_NS)
        assert tracks.ids.tolist() == [1]
        speeds[length] = float(np.hypot(*tracks.velocity[0]))
    assert speeds[4.5] == pytest.approx(8.0, abs=0.2)
    assert speeds[0.0] < 7.3
    assert tracks.boxes[0, 3:] == pytest.approx([4.5, 1.9])
