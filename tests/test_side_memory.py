import math

import numpy as np
import pytest

from m2da.config import ConfigError, ControllerConfig
from m2da.controller import Controller
from m2da.geometry import box_corners, point_box_gap, to_frame
from m2da.side_memory import SideMemory, steer_limits
from sim_client.vehicle import VehicleParams, VehicleState, step

BODY = (4.6, 1.9)


def _in_ego_frame(points: np.ndarray, car: VehicleState) -> np.ndarray:
    return to_frame(points, car.x, car.y, car.yaw)


def test_a_point_seen_beside_the_body_moves_with_the_car_through_a_turn_until_it_is_behind_its_centre():
    params, car = VehicleParams(), VehicleState(0.0, 0.0, 0.3, speed=2.0)
    world = np.array([[2.0 * math.cos(0.3) + 1.3 * math.sin(0.3), 2.0 * math.sin(0.3) - 1.3 * math.cos(0.3)]])
    memory = SideMemory(1.0, BODY, 0.1)
    seen = memory.update(_in_ego_frame(world, car), car.speed, car.yaw, 0)
    np.testing.assert_allclose(seen, [[2.0, -1.3]], atol=1e-9)
    for k in range(1, 30):  # the LiDAR sees it no more; the car turns left at 2 m/s
        car = step(car, 0.3, 0.1, 0.0, params)
        remembered = memory.update(np.zeros((0, 2)), car.speed, car.yaw, k * 50_000_000)
        truth = _in_ego_frame(world, car)
        if truth[0, 0] > 0.05:
            assert len(remembered) == 1 and np.abs(remembered - truth).max() < 0.01, (k, remembered, truth)
        elif truth[0, 0] < -0.05:
            assert len(remembered) == 0, (k, remembered, truth)
    assert truth[0, 0] < -0.05


def test_side_memory_keeps_only_the_band_beside_the_body_and_a_standing_car_keeps_it_where_it_was():
    memory = SideMemory(1.0, BODY, 0.1)
    points = np.array([[1.0, -1.2], [1.0, 1.9], [2.0, -2.5], [3.0, -1.0], [-0.5, 1.0]])
    np.testing.assert_allclose(memory.update(points, 0.0, 0.0, 0), points[:2])
    for k in range(1, 200):  # 10 s at rest, its speedometer reading up to 0.09 m/s
        kept = memory.update(np.zeros((0, 2)), 0.09 * (k % 2), 0.0, k * 50_000_000)
    np.testing.assert_allclose(kept, points[:2])
    assert len(SideMemory(0.0, BODY, 0.1).update(points, 0.0, 0.0, 0)) == 0


@pytest.mark.parametrize("x, gap", [(2.3, 0.1), (1.5, 0.3), (2.0, 0.6)])
def test_the_steer_limit_is_the_sharpest_turn_whose_inner_side_keeps_the_margin_from_a_point(x, gap):
    """The simulator's car, turning right at the limit for a point beside it, passes it the
    margin off; a steer 0.05 sharper comes nearer."""
    params, margin = VehicleParams(), 0.2
    point = np.array([[x, -(BODY[1] / 2 + margin + gap)]])
    left, right = steer_limits(point, BODY[1], margin, params.wheelbase, params.max_steer)
    assert left == 1.0 and 0 < right < 1

    def nearest(steer: float) -> float:
        car = VehicleState(0.0, 0.0, 0.0, speed=1.0, steer_angle=steer * params.max_steer)
        closest = math.inf
        for _ in range(200):
            car = step(car, steer, 0.05, 0.0, params)
            closest = min(closest, float(point_box_gap(point, car.box(params)[None])[0, 0]))
        return closest

    assert nearest(-right) == pytest.approx(margin, abs=0.01)
    assert nearest(-right - 0.05) < margin - 0.01
    assert steer_limits(np.array([[1.0, -1.1]]), BODY[1], margin, params.wheelbase, params.max_steer) == (1.0, 0.0)


def _drive_past_an_askew_car(side_band: float) -> float:
    """`long10` route 3 (session 27): the simulator's car at 1.5 m/s beside a car standing 30
    degrees askew, its rear corner 0.05 m off our right side and 2.2 m ahead of our centre,
    with a plan that goes on 2.3 m and turns right (9 m radius). The LiDAR's cells (0.25 m) of
    that car's outline come from 2.45 m out and further, as its body is too low to return
    anything nearer. The nearest (m) our body came to that car."""
    params, car = VehicleParams(), VehicleState(0.0, 0.0, 0.0, speed=1.5)
    askew = np.array([[3.69, -2.96, math.radians(-29.8), 4.5, 1.9]])
    corners = box_corners(askew)[0]
    outline = np.vstack([a + (b - a) * t[:, None] for a, b in zip(corners, np.roll(corners, -1, 0))
                         for t in [np.arange(0, 1, 0.05 / np.linalg.norm(b - a))]])
    s = np.arange(0, 30, 0.25)
    turned = np.clip(s - 2.3, 0, None) / 9.0
    path = np.column_stack([np.minimum(s, 2.3) + 9.0 * np.sin(turned), -9.0 * (1 - np.cos(turned))])
    ctrl, closest = Controller(ControllerConfig(side_band=side_band)), math.inf
    for k in range(80):  # 4 s
        ahead = _in_ego_frame(path, car)
        ahead = ahead[ahead[:, 0] > 0.1]
        along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ahead, axis=0), axis=1))])
        plan = np.column_stack([np.interp(0.75 * np.arange(1, 11), along, ahead[:, i]) for i in (0, 1)])
        seen = _in_ego_frame(outline, car)
        seen = seen[np.hypot(seen[:, 0], seen[:, 1]) >= 2.45]
        cells = np.unique(np.floor(seen / 0.25), axis=0) * 0.25 + 0.125
        control = ctrl.step(plan, car.speed, np.zeros(3), None, k * 50_000_000, cells, car.yaw)
        car = step(car, control.steer, control.throttle, control.brake, params)
        closest = min(closest, float(point_box_gap(outline, car.box(params)[None]).min()))
    assert car.x > 5.0  # it went on
    return closest


def test_a_car_does_not_turn_its_side_into_the_corner_beside_it_that_the_lidar_no_longer_sees():
    assert _drive_past_an_askew_car(0.0) < 0  # pure pursuit turns at once: the side strikes the corner
    assert _drive_past_an_askew_car(ControllerConfig().side_band) > 0.02  # straight on until past it (0.039 m)


def test_a_negative_side_band_is_refused_by_name():
    with pytest.raises(ConfigError, match=r"controller.side_band, side_margin=\(-1.0, 0.15\)"):
        ControllerConfig(side_band=-1.0)


def test_a_compass_that_reads_nan_is_refused_by_name():
    with pytest.raises(ValueError, match="yaw=nan"):
        Controller(ControllerConfig()).step(np.array([[1.0, 0.0], [2.0, 0.0]]), 1.0, np.zeros(3), None, 0,
                                            np.zeros((0, 2)), math.nan)
