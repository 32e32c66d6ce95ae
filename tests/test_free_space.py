import numpy as np
import pytest

from m2da.agents import Agents
from m2da.config import LIDAR_TRACKING, LidarConfig, override, preset
from m2da.free_space import FreeSpace, scan_free
from m2da.geometry import box_corners
from m2da.preprocess import SensorError, lidar_bev
from sim_client.lidar import Lidar, LidarSpec
from sim_client.scene import Prism

LIDAR = Lidar(LidarSpec())
DT_NS = 50_000_000  # 20 Hz, the simulator's frame rate


def _scan(ego, *boxes):
    """Ray-cast points (N, 4) in the ego frame for an ego at world (x, y, yaw) among boxes
    (x, y, yaw, length, width, height) standing on the ground."""
    prisms = [Prism(box_corners(b[:5])[0], 0.0, b[5], (0, 0, 0), "vehicle") for b in boxes]
    return LIDAR.scan(ego, prisms, 0.0, 0.0, np.random.default_rng(0))


def _cell(cfg, x, y):
    """The BEV (row, col) holding ego-frame point (x, y) m."""
    return int((cfg.x_max - x) // cfg.resolution), int((cfg.y_max - y) // cfg.resolution)


def test_a_scan_is_free_from_its_nearest_ground_return_to_the_first_obstacle():
    cfg = LidarConfig()
    free = scan_free(_scan((0.0, 0.0, 0.0), (12.0, 0.0, 0.0, 1.0, 4.0, 2.0)), cfg)
    # before the box; behind it; just before its face (clearance); beside; in the blind zone under the LiDAR
    places = [(8.0, 0.0), (14.0, 0.0), (11.4, 0.0), (8.0, 8.0), (1.0, 0.0)]
    assert [bool(free[_cell(cfg, x, y)]) for x, y in places] == [True, False, False, True, False]
    with pytest.raises(SensorError, match=r"lidar points of shape \(5,\)"):
        scan_free(np.zeros(5, np.float32), cfg)


def test_what_was_seen_free_stays_where_it_was_on_the_ground_as_the_grid_scrolls():
    cfg = LidarConfig()
    space = FreeSpace(cfg, memory=3.0)
    space.update(scan_free(_scan((0.0, 0.0, 0.0)), cfg), (0.0, 0.0, 0.0), DT_NS)
    blind = np.zeros(cfg.grid, bool)  # a scan that sees nothing free, after the ego drove 20 m
    age = space.update(blind, (20.0, 0.0, 0.0), DT_NS + 2_000_000_000)
    assert age[_cell(cfg, 0.1, 5.1)] == pytest.approx(2.0)  # ground (20, 5), 20 m off the grid's first centre
    assert np.isinf(age[_cell(cfg, 12.1, 5.1)])  # ground (32, 5): 32 m ahead at first, past the first scan's rings
    age = space.update(blind, (20.0, 0.0, 0.0), DT_NS + 4_000_000_000)
    assert np.isinf(age[_cell(cfg, 0.1, 5.1)])  # seen 4 s ago: forgotten


def _drive(cfg, ego_speed, agent_at, seconds=3.0, size=(4.5, 1.8, 1.5)):
    """The ego drives along x at ego_speed past an agent at agent_at(t) -> (x, y, yaw) of size
    (length, width, height) m; the tracks each frame."""
    agents = Agents(cfg)
    out = []
    for k in range(round(seconds / (DT_NS * 1e-9))):
        t = k * DT_NS * 1e-9
        ego = (ego_speed * t, 0.0, 0.0)
        car = (*agent_at(t), *size)
        points = _scan(ego, car)
        _, tracks = agents.track_lidar(lidar_bev(points, cfg.lidar), scan_free(points, cfg.lidar), ego_speed, 0.0,
                                       (k + 1) * DT_NS)
        out.append(tracks)
    return out


@pytest.fixture(scope="module")
def car_tracking():
    cfg = override(preset("tiny"), *[f"tracker.{k}={v}" for k, v in LIDAR_TRACKING.items()])
    return cfg, override(cfg, "tracker.evidence_hits=0")


def test_a_parked_car_coming_into_view_is_not_output(car_tracking):
    """Driving by at 6 m/s, the ego sees the car's rear, then its side: the cluster's centre
    slides as a moving car's would, but it fills no cell that was seen free."""
    cfg, without_evidence = car_tracking
    parked = lambda t: (18.0, -3.2, 0.0)  # noqa: E731
    assert sum(len(t) for t in _drive(cfg, 6.0, parked)) == 0
    assert sum(len(t) for t in _drive(without_evidence, 6.0, parked)) > 0  # what the evidence rule removes


def test_a_car_crossing_ahead_is_output_with_its_velocity(car_tracking):
    cfg, _ = car_tracking
    tracks = _drive(cfg, 1.0, lambda t: (16.0, -10.0 + 5.0 * t, np.pi / 2))[-1]
    assert len(tracks) == 1
    assert tracks.velocity[0] == pytest.approx((0.0, 5.0), abs=1.0)


def test_a_walker_stays_output_as_it_crosses_close_before_a_standing_car(car_tracking):
    """3.5 m ahead is nearer than the LiDAR's nearest ground return (4.7 m): the walker fills
    cells never seen free there, but it was seen moving in while farther off."""
    cfg, _ = car_tracking
    frames = _drive(cfg, 0.0, lambda t: (3.5, -8.0 + 1.4 * t, np.pi / 2), seconds=6.0, size=(0.5, 0.5, 1.8))
    ahead = frames[round(8.0 / 1.4 / (DT_NS * 1e-9))]  # the walker straight ahead
    assert len(ahead) == 1 and ahead.boxes[0, :2] == pytest.approx((3.5, 0.0), abs=0.4)
    assert ahead.velocity[0] == pytest.approx((0.0, 1.4), abs=0.3)
