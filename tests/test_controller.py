import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import linprog

from m2da import controller
from m2da.config import ConfigError, ControllerConfig, M2DAConfig, override
from m2da.controller import (
    Controller,
    driven,
    free_distance,
    meets_standing,
    path_samples,
    pure_pursuit,
    safe_speed,
    shifted,
)
from m2da.geometry import box_corners, boxes_overlap, point_box_gap, to_frame
from m2da.tracking import Tracks

CFG = ControllerConfig()
NUDGE = ControllerConfig(nudge_after=3.0)  # the nudge tests' times: stood 3 s
STRAIGHT = np.stack([np.arange(1, 11) * 2.0, np.zeros(10)], 1)  # 4 m/s plan
TURNED_BACK = np.stack([np.arange(1, 11) * 2.0, -np.arange(1, 11) * 0.5], 1)  # 14 degrees right


def _lp(v0, s1, s2, cfg):
    """The safety program solved numerically: maximise v1 over (v1, v2)."""
    t, a, vmax = cfg.safety_dt, cfg.max_accel, cfg.max_speed
    A = [[t, 0], [2 * t, t], [1, 0], [-1, 0], [-1, 1], [1, -1]]
    b = [2 * s1 - v0 * t, 2 * s2 - v0 * t, v0 + a * t, a * t - v0, a * t, a * t]
    res = linprog([-1, 0], A_ub=A, b_ub=b, bounds=[(0, vmax), (0, vmax)])
    return res.x[0] if res.status == 0 else None


def test_safe_speed_matches_a_numerical_solver():
    rng = np.random.default_rng(0)
    for _ in range(300):
        v0, s1, s2 = rng.uniform(0, 6), rng.uniform(0, 6), rng.uniform(0, 12)
        exact, numeric = safe_speed(v0, s1, s2, CFG), _lp(v0, s1, s2, CFG)
        if numeric is None:
            assert exact is None, (v0, s1, s2)
        else:
            assert exact == pytest.approx(numeric, abs=1e-6), (v0, s1, s2)


def test_safe_speed_known_cases():
    assert safe_speed(4.0, 100, 100, CFG) == pytest.approx(4.5)   # free road: a_max limits
    assert safe_speed(5.0, 100, 100, CFG) == pytest.approx(5.0)   # v_max limits
    assert safe_speed(0.0, 0.5, 1.0, CFG) == pytest.approx(0.5)    # s1 and a_max tie
    assert safe_speed(4.0, 1.0, 2.0, CFG) is None                  # too close to stop comfortably


def test_box_overlap_and_free_distance():
    a = np.array([[0, 0, 0, 4, 2.0]])
    b = np.array([[3.9, 0, 0, 4, 2], [4.1, 0, 0, 4, 2], [2.9, 2.9, np.pi / 4, 2, 2]])
    assert boxes_overlap(a, b).tolist() == [[True, False, False]]
    samples = path_samples(STRAIGHT, 0.25, 25.0)
    assert samples[-1, 3] == pytest.approx(25.0) and samples[-1, 0] == pytest.approx(25.0)
    # obstacle rear at 8 m, ego front 1.85 m ahead of its centre: free until 6.15 m
    assert free_distance(samples, np.array([[10.0, 0, 0, 4, 2]]), (3.7, 2.0)) == pytest.approx(6.0)
    assert free_distance(samples, np.array([[10.0, 5.0, 0, 4, 2]]), (3.7, 2.0)) == pytest.approx(25.0)


def _tracks(boxes, velocity=None):
    boxes = np.asarray(boxes, float)
    velocity = np.zeros((len(boxes), 2)) if velocity is None else np.asarray(velocity, float)
    predicted = boxes[:, None, :2] + np.array([0.5, 1.0])[None, :, None] * velocity[:, None]
    return Tracks(np.arange(len(boxes)), boxes, velocity, predicted, np.zeros(len(boxes)))


def test_cruise_and_steer_sign():
    ctrl = Controller(CFG)
    c = ctrl.step(STRAIGHT, 3.0, np.zeros(3), None, 0)
    assert c.reason == "cruise" and c.throttle > 0 and c.brake == 0
    assert c.desired_speed == pytest.approx(4.0) and c.target_speed == pytest.approx(3.5)  # a_max * t
    left = np.stack([np.arange(1, 11) * 2.0, np.arange(1, 11) * 0.8], 1)
    assert Controller(CFG).step(left, 3.0, np.zeros(3), None, 0).steer > 0
    assert Controller(CFG).step(left * [1, -1], 3.0, np.zeros(3), None, 0).steer < 0


def test_steering_follows_the_plan_at_the_aim_distance_not_its_first_waypoint():
    kinked = STRAIGHT.copy()
    kinked[0] = [1.4, 0.35]  # the first waypoint 14 degrees left, the rest straight ahead
    assert abs(Controller(CFG).step(kinked, 4.0, np.zeros(3), None, 0).steer) < 0.02
    x = np.arange(1, 11) * 2.0
    bend = np.stack([x, -0.05 * x ** 2], 1)  # bending right: 0.8 m off the lane's line at 4 m
    assert Controller(CFG).step(bend, 4.0, np.zeros(3), None, 0).steer < -0.1
    with pytest.raises(ConfigError, match="controller.aim_distance=0"):
        ControllerConfig(aim_distance=0)


def test_pure_pursuit_turns_the_wheels_onto_the_circle_through_the_aim_point():
    radius, wheelbase, max_steer = 10.0, 2.8, math.radians(35)
    for theta in (0.2, 0.5):  # the aim point on a left circle of 10 m through the car
        aim = np.array([radius * math.sin(theta), radius * (1 - math.cos(theta))])
        assert pure_pursuit(aim, wheelbase, max_steer) * max_steer == pytest.approx(math.atan(wheelbase / radius))
        assert pure_pursuit(aim * [1, -1], wheelbase, max_steer) < 0
    assert pure_pursuit(np.array([1.0, 3.0]), wheelbase, max_steer) == 1.0  # beyond full lock


def test_the_median_over_the_aim_span_steers_through_near_waypoints_that_point_the_wrong_way():
    """long10 route 0, 451 s: the first two waypoints right, the rest of the left turn left."""
    plan = np.array([[2.8, -0.6], [3.7, -0.0], [4.9, 0.7], [6.2, 1.5], [7.6, 2.3], [8.9, 3.2], [10.2, 4.0],
                     [11.6, 4.9], [12.9, 5.8], [14.2, 6.7]])
    one_point = Controller(ControllerConfig(aim_span=1.0)).step(plan, 3.0, np.zeros(3), None, 0).steer
    spanned = Controller(ControllerConfig(aim_span=2.0)).step(plan, 3.0, np.zeros(3), None, 0).steer
    assert one_point < 0.05 and spanned > 0.2
    circle = np.array([[10 * math.sin(a), 10 * (1 - math.cos(a))] for a in np.linspace(0.15, 1.5, 10)])
    spanned_cfg = ControllerConfig(aim_span=2.0)
    steer = Controller(spanned_cfg).step(circle, 3.0, np.zeros(3), None, 0).steer
    on_circle = steer * math.radians(CFG.max_steer_angle)
    assert on_circle == pytest.approx(math.atan(CFG.wheelbase / 10.0), rel=0.02)  # the points on one circle
    with pytest.raises(ConfigError, match="controller.aim_span=0.5"):
        ControllerConfig(aim_span=0.5)


def _drive_a_junction_turn(steering: str, aim_span: float = CFG.aim_span) -> float:
    """The simulator's car fed its path ahead as the plan through a left turn of 8 m radius
    at 3 m/s: the most metres it leaves the path by."""
    from sim_client.vehicle import VehicleParams, VehicleState, step
    arc = np.linspace(0, math.pi / 2, 40)[1:]
    path = np.vstack([np.stack([np.linspace(-20, 0, 41), np.zeros(41)], 1),
                      np.stack([8 * np.sin(arc), 8 * (1 - np.cos(arc))], 1),
                      np.stack([np.full(40, 8.0), 8 + np.linspace(0.5, 20, 40)], 1)])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    params, car = VehicleParams(), VehicleState(-18.0, 0.0, 0.0, speed=3.0)
    ctrl, worst = Controller(ControllerConfig(steering=steering, aim_span=aim_span)), 0.0
    for k in range(300):  # 15 s
        near = int(np.argmin(np.linalg.norm(path - car.position, axis=1)))
        worst = max(worst, float(np.linalg.norm(path[near] - car.position)))
        ahead = s[near] + 1.5 * np.arange(1, 11)  # 3 m/s, 0.5 s apart
        if ahead[-1] > s[-1]:
            break
        xy = np.stack([np.interp(ahead, s, path[:, 0]), np.interp(ahead, s, path[:, 1])], 1) - car.position
        c, n = math.cos(car.yaw), math.sin(car.yaw)
        plan = np.stack([c * xy[:, 0] + n * xy[:, 1], c * xy[:, 1] - n * xy[:, 0]], 1)
        control = ctrl.step(plan, car.speed, np.zeros(3), None, k * 50_000_000)
        car = step(car, control.steer, control.throttle, control.brake, params)
    return worst


def test_pure_pursuit_holds_a_junction_turn_that_the_turn_pid_runs_wide_of():
    assert _drive_a_junction_turn("pure_pursuit") < 0.4  # 0.31 m here
    assert _drive_a_junction_turn("pure_pursuit", aim_span=2.0) < 0.6  # 0.52 m: the median over 4-8 m cuts more
    assert _drive_a_junction_turn("pid") > 0.8  # 0.88 m


def test_the_controller_knows_the_simulated_car():
    from sim_client.vehicle import VehicleParams
    assert CFG.wheelbase == VehicleParams().wheelbase
    assert math.radians(CFG.max_steer_angle) == pytest.approx(VehicleParams().max_steer)
    with pytest.raises(ConfigError, match="controller.steering='stanley'"):
        ControllerConfig(steering="stanley")
    with pytest.raises(ConfigError, match="controller.max_steer_angle=90"):
        ControllerConfig(max_steer_angle=90)


def test_a_car_gone_on_past_the_line_keeps_commit_speed_where_its_plan_crawls():
    """`long10` route 1, repetition 2 (session 33): moved off from a stand 0.9 m before the
    line, the car's front 1.7 m past it at yellow, the plan crawled at 0.7 m/s and the light
    turned red with the tail on the line. Gone on, the target is commit_speed; with the rule
    off it is the plan's."""
    go, crawl, dark = STRAIGHT, np.array([[0.35 * (k + 1), 0.0] for k in range(10)]), np.zeros(3)  # 0.7 m/s
    for cfg, gone_on in ((CFG, 2.5), (ControllerConfig(commit_speed=0.0), 0.7)):
        ctrl = Controller(cfg)
        ctrl.step(go, 0.0, np.array([0.9, 0, 0]), None, 0)
        ctrl.step(crawl, 0.0, dark, None, int(2.5 * S))  # let go
        for k in range(1, 11):  # 2 m/s for 1 s: 2 m on
            ctrl.step(go, 2.0, dark, None, int((2.5 + 0.1 * k) * S))
        c = ctrl.step(crawl, 2.0, np.array([0.9, 0, 0]), None, int(3.6 * S))
        assert (c.reason, c.desired_speed, c.target_speed) == ("cruise", pytest.approx(0.7), pytest.approx(gone_on))
    with pytest.raises(ConfigError, match="controller.commit_speed"):
        ControllerConfig(commit_speed=6.0)


def test_standing_at_a_stop_does_not_steer_after_its_plan():
    ctrl = Controller(CFG)
    stop_plan = np.array([[-0.09, -0.74]] + [[0.2, 0.4]] * 9) * 0.05  # centimetres, pointing anywhere
    for k, noisy_speed in enumerate([0.03, 0.08, 0.0, 0.12, 0.05]):
        c = ctrl.step(stop_plan, noisy_speed, np.array([0.9, 0, 0]), None, k * 50_000_000)
        assert c.brake == 1.0 and c.steer == 0.0
    assert ctrl.step(STRAIGHT, 0.05, np.zeros(3), None, 300_000_000).steer == pytest.approx(0.0, abs=1e-9)


NO_COMMIT = ControllerConfig(commit_span=0.0)  # no after-stand rule: a creep's stop runs the expert's distance


def _stood_at_a_light(plan: np.ndarray) -> Controller:
    """A controller without the after-stand rule whose car stood for a red light at 0 s and
    was let go at 4.9 s: a stop that begins within creep_window (10 s) of that is a creep's."""
    ctrl = Controller(NO_COMMIT)
    ctrl.step(plan, 0.0, np.array([0.9, 0, 0]), None, 0)
    assert ctrl.step(plan, 0.0, np.zeros(3), None, 4_900_000_000).reason == "cruise"
    return ctrl


S = 1_000_000_000  # ns


def test_a_red_light_stops_a_creeping_car_where_the_experts_stop_from_that_speed_ends():
    plan, red = np.array([[1.5 * (k + 1), 0.0] for k in range(10)]), np.array([0.9, 0, 0])  # 3 m/s
    ctrl = _stood_at_a_light(plan)
    first = ctrl.step(plan, 3.0, red, None, 5 * S)  # (3 + 1.5)^2 / 4 = 5.06 m to go: 4.5 m/s, the plan's 3 rules
    assert (first.reason, first.target_speed) == ("red_light", pytest.approx(3.0))
    near = ctrl.step(plan, 3.0, red, None, int(6.5 * S))  # 4.5 m driven, 0.56 m to go
    assert near.target_speed == pytest.approx(1.5) and near.brake == 1.0
    assert ctrl.step(plan, 2.0, red, None, int(7.5 * S)).target_speed == 0.0  # 2 m more: there
    assert ctrl.step(plan, 0.0, red, None, 8 * S).brake == 1.0
    assert ctrl.step(plan, 0.0, np.zeros(3), None, int(9.5 * S)).reason == "red_light"  # held 2 s
    green = ctrl.step(plan, 0.0, np.zeros(3), None, int(10.1 * S))
    assert green.reason == "cruise" and green.throttle > 0
    again = ctrl.step(plan, 3.0, red, None, int(10.6 * S))  # a new stop has its whole distance again
    assert again.target_speed == pytest.approx(3.0)
    assert ctrl.step(plan, 0.05, red, None, int(11.1 * S)).target_speed == 0.0  # stood early: stays
    assert ctrl.step(plan, 0.0, red, None, int(11.6 * S)).brake == 1.0


@pytest.mark.parametrize("speed, distance", [(5.0, 8.0), (4.0, 7.5625), (2.5, 4.0), (1.0, 1.5625)])
def test_a_creeps_stop_distance_is_the_experts_from_that_speed_at_most_light_stop_distance(speed, distance):
    """The expert starts to stop (the heads' label) (v + 1.5)^2 / 4 m before 1 m short of the line."""
    plan = np.array([[speed / 2 * (k + 1), 0.0] for k in range(10)])
    ctrl = _stood_at_a_light(plan)
    ctrl.step(plan, speed, np.array([0.9, 0, 0]), None, 5 * S)
    assert ctrl.stop_left == pytest.approx(distance)
    with pytest.raises(ConfigError, match="controller.stop_margin=-1"):
        ControllerConfig(stop_margin=-1)


def test_only_a_stop_within_creep_window_of_standing_for_one_starts_at_the_experts_distance():
    ctrl = Controller(ControllerConfig(commit_span=0.0, light_stop_expert=False))
    red, plan = np.array([0.9, 0, 0]), np.array([[1.25 * (k + 1), 0.0] for k in range(10)])
    ctrl.step(plan, 2.5, red, None, 0)
    assert ctrl.stop_left == pytest.approx(CFG.light_stop_distance)  # the first approach: 8 m, not 4
    ctrl.step(plan, 0.0, red, None, 3 * S)  # stood for it
    assert ctrl.step(plan, 0.0, np.zeros(3), None, int(5.5 * S)).reason == "cruise"  # the output fell: it creeps
    ctrl.step(plan, 2.5, red, None, int(5.6 * S))  # and fires again 2.6 s after standing, 0.25 m on
    assert ctrl.stop_left == pytest.approx(4.0)
    ctrl.step(plan, 0.0, red, None, 9 * S)
    assert ctrl.step(plan, 0.0, np.zeros(3), None, int(11.5 * S)).reason == "cruise"
    ctrl.step(plan, 2.5, np.zeros(3), None, int(19.5 * S))  # 20 m on, past that light
    ctrl.step(plan, 2.5, red, None, int(19.6 * S))  # 10.6 s after it last stood: a stop of its own
    assert ctrl.stop_left == pytest.approx(CFG.light_stop_distance)
    with pytest.raises(ConfigError, match="controller.creep_window=-1"):
        ControllerConfig(creep_window=-1)


def test_a_red_light_firing_just_after_moving_off_from_a_stand_stands_the_car_again_at_once():
    """`long10` route 8 (session 25): standing 1.7 m past the line at yellow, the car moved off;
    the light turned red 0.3 m on at 1 m/s, and the output read 0.97. The expert's distance
    from 1 m/s, 1.56 m, rolled it on while the output held; now it brakes at stop_decel."""
    plan, red, dark = np.array([[0.5 * (k + 1), 0.0] for k in range(10)]), np.array([0.97, 0, 0]), np.zeros(3)
    for cfg, left in ((CFG, 1.0 ** 2 / (2 * CFG.stop_decel)), (NO_COMMIT, (1.0 + CFG.stop_margin) ** 2 / 4)):
        ctrl = Controller(cfg)
        ctrl.step(plan, 0.0, red, None, 0)
        assert ctrl.step(plan, 0.0, dark, None, int(2.5 * S)).reason == "cruise"  # let go
        for k in range(1, 4):  # 0.3 m at 1 m/s
            ctrl.step(plan, 1.0, dark, None, int((2.5 + 0.1 * k) * S))
        again = ctrl.step(plan, 1.0, red, None, int(2.9 * S))
        assert again.reason == "red_light" and ctrl.stop_left == pytest.approx(left)
    assert ctrl.step(plan, 1.0, red, None, int(3.1 * S)).brake == 0.0  # no commit: 1.36 m to go, it rolls on
    ctrl = Controller(CFG)
    ctrl.step(plan, 0.0, red, None, 0)
    ctrl.step(plan, 0.0, dark, None, int(2.5 * S))
    ctrl.step(plan, 1.0, dark, None, int(2.8 * S))
    ctrl.step(plan, 1.0, red, None, int(2.9 * S))
    assert ctrl.step(plan, 0.9, red, None, int(3.0 * S)).brake == 1.0  # 0.16 m to go: braking


def _refired_after_a_stop_that_ended_rolling(rolling: float, speed: float, gap: float) -> Controller:
    """A red light (0.9) that fired at 3.6 m/s, 6.5 m to go by the expert's distance; the car
    rolled on at `rolling` m/s (its plan slowed it) with the output off from 1 s, the stop ended
    at 3 s with the car still rolling, and the output fired again `gap` s later at `speed` m/s."""
    ctrl, red, dark = Controller(CFG), np.array([0.9, 0, 0]), np.zeros(3)
    plan = np.array([[0.25 * (k + 1), 0.0] for k in range(10)])
    for k in range(30):
        v = 3.6 if k == 0 else rolling
        assert ctrl.step(plan, v, red if k < 10 else dark, None, k * S // 10).reason == "red_light"
    assert ctrl.step(plan, rolling, dark, None, 3 * S).reason != "red_light"  # ended, rolling
    for k in range(1, int(round(gap * 10))):
        ctrl.step(plan, speed, dark, None, 3 * S + k * S // 10)
    assert ctrl.step(plan, speed, red, None, 3 * S + int(round(gap * 10)) * S // 10).reason == "red_light"
    return ctrl


def test_a_red_light_firing_just_after_its_stop_ended_rolling_goes_on_from_what_that_stop_had_left():
    """`long10` route 8 (repetition 1, session 48): a false firing at green slowed the car to
    0.4 m/s 1.3 m before the line and its stop ended there; the light turned yellow, and the
    output fired again 0.5 m on at 1.6 m/s. The expert's distance from 1.6 m/s, 2.4 m, stood the
    car 1.4 m past the line. Now it stops at stop_decel, in 0.64 m."""
    fresh = (3.6 + CFG.stop_margin) ** 2 / 4
    ctrl = _refired_after_a_stop_that_ended_rolling(2.0, 1.6, 0.4)  # 0.70 m left, 0.64 m driven
    assert ctrl.stop_left == pytest.approx(1.6 ** 2 / (2 * CFG.stop_decel))
    # what that stop had left, where that is less than a fresh stop's and more than stop_decel's
    slow = _refired_after_a_stop_that_ended_rolling(1.0, 3.0, 0.1)
    assert slow.stop_left == pytest.approx(fresh - 2.9 * 1.0 - 0.3)
    # commit_after m on, a stop of its own: the expert's distance
    far = _refired_after_a_stop_that_ended_rolling(2.0, 1.6, 1.0)
    assert far.stop_left == pytest.approx((1.6 + CFG.stop_margin) ** 2 / 4)


def test_a_creeps_stand_keeps_the_patience_of_the_stand_before_it_and_no_other_stand_does():
    """`long10` route 1, light 4037 (session 26): standing 1.1 m before the line from yellow, the
    output read 0.99 at red and 0.07 at green, and the stop ended; 0.3 m on it fired at 0.53,
    and standing it read 0.47 through the green. The creep's stand counted red_light_patience
    (20 s) anew and outlasted the green, about 25 s lost; it now counts from the first stand."""
    plan, dark = np.array([[0.5 * (k + 1), 0.0] for k in range(10)]), np.zeros(3)

    def red(p: float) -> np.ndarray:
        return np.array([p, 0, 0])

    ctrl = Controller(CFG)
    assert {ctrl.step(plan, 0.0, red(0.99), None, k * S // 2).reason for k in range(34)} == {"red_light"}
    assert ctrl.step(plan, 0.0, red(0.07), None, 17 * S).reason == "red_light"  # green: held 2 s
    assert ctrl.step(plan, 0.0, red(0.07), None, int(19.5 * S)).reason == "cruise"
    for k in range(1, 5):  # 0.3 m at 0.75 m/s
        ctrl.step(plan, 0.75, red(0.35), None, int((19.5 + 0.1 * k) * S))
    assert ctrl.step(plan, 0.75, red(0.53), None, 20 * S).reason == "red_light"  # a creep's stop
    reasons = [ctrl.step(plan, 0.0, red(0.47), None, int((20.5 + 0.5 * k) * S)).reason for k in range(12)]
    assert reasons[0] == "red_light" and reasons[-1] == "cruise"  # 20 s after the first stand: a green's fall
    # driven on past the junction (commit_span), a stand is one of its own: 0.88 at green 5 s in
    # does not end it
    for k in range(1, 22):
        ctrl.step(plan, 10.0, dark, None, int((26.5 + 0.1 * k) * S))
    assert ctrl.patience_since is None
    later = [ctrl.step(plan, 0.0, red(0.99 if k < 10 else 0.88), None, (30 + k) * S // 2).reason for k in range(20)]
    assert set(later) == {"red_light"}
    # a stop that ends while the car rolls (no stand to creep from) carries nothing either: on
    # `long10` route 6's replay a stand 25 s later ended at once
    ctrl = Controller(CFG)
    ctrl.step(plan, 0.3, red(0.9), None, 0)  # braking under brake_speed: a stand begins
    ctrl.step(plan, 1.0, red(0.9), None, S // 2)  # and rolls on, the stop held
    assert ctrl.step(plan, 1.0, dark, None, 3 * S).reason == "cruise"  # off while rolling
    later = [ctrl.step(plan, 0.0, red(0.99 if k < 10 else 0.88), None, (50 + k) * S // 2).reason for k in range(20)]
    assert set(later) == {"red_light"}


CREEP = ControllerConfig(creep_plan=10.5)  # the creep rule on, as in sessions 46-48


def _creep_at_a_green(creep: list[tuple], cfg: ControllerConfig = CREEP, wait: float = 0.0):
    """A car that stood for a red light (0.99, its plan ending 3.4 m ahead) 10 s, stood on at
    green (0.16, 11.4 m) until the stop ended, `wait` s more, moved off at 0.5 m/s and fired
    again at 0.55 0.1 m on; then for each (p, seconds, reach) in `creep` it stood with the
    output at p and its plan ending reach m ahead. -> the reasons of those stands, every 0.1 s,
    and step(p, speed, reach) -> Control, which goes on from there."""
    ctrl, t = Controller(cfg), 0

    def step(p: float, speed: float, reach: float):
        nonlocal t
        t += S // 10
        plan = np.array([[reach * (k + 1) / 10, 0.0] for k in range(10)])
        return ctrl.step(plan, speed, np.array([p, 0, 0]), None, t)

    assert {step(0.99, 0.0, 3.4).reason for _ in range(100)} == {"red_light"}
    while step(0.16, 0.0, 11.4).reason == "red_light":
        pass
    for _ in range(int(round(wait * 10))):
        step(0.16, 0.0, 11.4)
    step(0.16, 0.5, 11.4)
    assert step(0.55, 0.5, 11.4).reason == "red_light"  # 0.1 m on: a creep's stop
    reasons = [step(p, 0.0, reach).reason for p, seconds, reach in creep for _ in range(int(round(seconds * 10)))]
    return reasons, step


def test_a_creeps_stand_at_a_green_ends_once_the_plan_has_gone_on_for_signal_hold():
    """`long10` route 0's light at 197 s (sessions 44-45): standing 0.9 m before the line, the
    stop ended at green, the output fired again 0.1 m on and read 0.34 standing there, with the
    plan ending 11.6 m ahead; the car stood through the yellow and the red, 27 s. Gone on, it
    does not stop for that output until it has driven commit_span m with the output off."""
    reasons, step = _creep_at_a_green([(0.52, 6.0, 11.6)])
    assert set(reasons[:19]) == {"red_light"} and set(reasons[21:]) == {"cruise"}
    assert {step(0.52, 1.0, 11.6).reason for _ in range(30)} == {"cruise"}  # 3 m on, still firing
    for _ in range(100):
        step(0.0, 2.0, 11.6)  # 20 m on with the output off: past the junction
    assert step(0.55, 2.0, 11.6).reason == "red_light"  # the next light stops it
    off, _ = _creep_at_a_green([(0.52, 6.0, 11.6)], ControllerConfig(creep_plan=0.0))
    assert set(off) == {"red_light"}
    # a plan ending short of creep_plan (9.5 m at red, 1.0 m past the line: route 4), an output
    # that rises (the light turned yellow), or a plan far for less than signal_hold keep the stop
    kept = ([(0.52, 6.0, 9.5)], [(0.52, 1.0, 11.6), (0.84, 5.0, 11.6)], [(0.52, 1.5, 11.6), (0.52, 0.5, 5.1)] * 3)
    for creep in kept:
        assert set(_creep_at_a_green(creep)[0]) == {"red_light"}
    # so does a firing that came over signal_hold s after the stand before ended: a car held at
    # green by a walker at its front (route 0, session 44) read 0.86 at the yellow 8 s later
    assert set(_creep_at_a_green([(0.52, 4.0, 12.1)], wait=3.0)[0]) == {"red_light"}
    with pytest.raises(ConfigError, match="controller.creep_plan=-1"):
        ControllerConfig(creep_plan=-1)


def test_the_creep_rule_is_off_by_default_as_a_creeps_firing_can_be_the_light_turning():
    """`long10` route 7 (repetition 1, session 48): in a chain of creeps' stands at green
    (0.09-0.28), the light turned yellow as a stop ended, the output fired again at 0.94 with
    the plan 13.8 m ahead, and with no rise over that stand's own readings the rule sent the
    car on 2 s later, across the line at red. Route 8: standing 1.4 m past the line, the
    output read 0.26 at yellow, which ended the stop as red came, and fired again at 0.71 with
    the plan 11.5 m ahead: the same."""
    assert ControllerConfig().creep_plan == 0.0
    for creep in ([(0.94, 5.0, 13.8)], [(0.71, 5.0, 11.5)]):
        assert set(_creep_at_a_green(creep, CFG)[0]) == {"red_light"}
        assert set(_creep_at_a_green(creep)[0]) == {"red_light", "cruise"}  # the rule on: gone at red


def test_a_creeps_stand_at_a_green_ends_through_the_outputs_drift_and_flicker_not_through_a_yellow():
    """`long10` route 3's light at 160 s (repetition 1, session 47's check drive with `signal_drop`
    0.6): standing 3.7 m back at green, a creep's stop read 0.63, drifting to 0.67-0.68 over 3
    s, with the plan ending 12.5-13.3 m ahead, and the car stood through the yellow and the red
    (28 s): a rise of 0.05 was read as the light turning. The smallest rise seen at a yellow was
    0.19 (0.20 to 0.39, repetition 1's route 0, session 45); creep_margin 0.15 tells the two
    apart."""
    drift = [(0.63, 1.0, 12.9), (0.66, 1.0, 12.7), (0.69, 4.0, 12.7)]
    flicker = [(0.63, 0.1, 12.7), (0.70, 0.1, 12.7)] * 30
    for creep in (drift, flicker):
        reasons, _ = _creep_at_a_green(creep)
        assert reasons[-1] == "cruise" and "red_light" in reasons
        assert set(_creep_at_a_green(creep, ControllerConfig(creep_plan=10.5, creep_margin=0.05))[0]) == {"red_light"}
    yellow = [(0.52, 1.0, 12.7), (0.71, 5.0, 12.7)]  # a rise of 0.19
    assert set(_creep_at_a_green(yellow)[0]) == {"red_light"}
    # nor, once the light has turned, a plan that reaches far at red when the rise is long past
    # (11.8 m standing 3.7 m back, route 6, session 48)
    red = [(0.52, 1.0, 5.0), (0.84, 3.0, 8.0), (0.99, 10.0, 11.8)]
    assert set(_creep_at_a_green(red)[0]) == {"red_light"}
    with pytest.raises(ConfigError, match="controller.creep_margin=1"):
        ControllerConfig(creep_margin=1)


def test_a_car_gone_on_past_the_line_after_a_stand_does_not_stop_for_the_light_turning_yellow():
    """`long10` route 5 (session 24): held 0.3 m before the line at green, the car moved off;
    the light turned yellow 2.7 m on, its front 2.4 m past the line, and the output read 0.70."""
    plan, red, dark = np.array([[1.0 * (k + 1), 0.0] for k in range(10)]), np.array([0.7, 0, 0]), np.zeros(3)  # 2 m/s
    for cfg, stops in ((CFG, False), (ControllerConfig(commit_span=0.0), True)):  # off: it stops
        ctrl = Controller(cfg)
        ctrl.step(plan, 0.0, red, None, 0)
        assert ctrl.step(plan, 0.0, dark, None, int(2.5 * S)).reason == "cruise"  # let go
        for k in range(1, 21):  # 2 m/s for 2 s: 4 m on
            ctrl.step(plan, 2.0, dark, None, int((2.5 + 0.1 * k) * S))
        yellow = ctrl.step(plan, 2.0, red, None, int(4.6 * S))
        assert yellow.reason == ("red_light" if stops else "cruise")
    # through the junction (commit_span m) with the output off, the next light stops it again
    ctrl = Controller(CFG)
    ctrl.step(plan, 0.0, red, None, 0)
    ctrl.step(plan, 0.0, dark, None, int(2.5 * S))
    stamps = [int((2.5 + 0.1 * k) * S) for k in range(1, 121)]  # 24 m at 2 m/s
    reasons = [ctrl.step(plan, 2.0, red if 20 <= k < 40 else dark, None, t).reason for k, t in enumerate(stamps)]
    assert "red_light" not in reasons  # the yellow 4-8 m on, and its 2 s of hold, are let pass
    assert ctrl.step(plan, 2.0, red, None, stamps[-1] + S // 10).reason == "red_light"
    with pytest.raises(ConfigError, match="controller.commit_after, commit_span"):
        ControllerConfig(commit_after=5.0, commit_span=3.0)


@pytest.mark.parametrize("speed, light_stop", [(5.0, 8.0), (4.0, 7.5625), (2.2, 3.4225)])
def test_a_red_light_stops_the_car_past_its_first_firing_by_the_least_of_8_m_and_the_experts_stop(speed, light_stop):
    """A firing 4 m before the line at 2.2 m/s stands the car before it, not 4 m past it (`long10`
    routes 1 and 3 of repetition 1, session 46); a stop sign's stop runs stop_distance."""
    plan = np.array([[speed / 2 * (k + 1), 0.0] for k in range(10)])
    cfg = ControllerConfig(light_stop_distance=8.0, stop_distance=7.0)
    light, sign, fixed = Controller(cfg), Controller(cfg), Controller(dataclasses.replace(cfg, light_stop_expert=False))
    for ctrl, traffic in ((light, [0.9, 0, 0]), (sign, [0, 0.9, 0]), (fixed, [0.9, 0, 0])):
        ctrl.step(plan, speed, np.array(traffic), None, 0)
    assert (light.stop_left, sign.stop_left, fixed.stop_left) == (pytest.approx(light_stop), 7.0, 8.0)
    with pytest.raises(ConfigError, match="controller.light_stop_expert=1: expected true or false"):
        override(M2DAConfig(), "controller.light_stop_expert=1")
    with pytest.raises(ConfigError, match="controller.light_stop_distance=-1"):
        ControllerConfig(light_stop_distance=-1)


def test_a_red_light_output_that_drops_for_a_moment_keeps_its_stop_and_distance():
    ctrl, red, dark = Controller(CFG), np.array([0.9, 0, 0]), np.zeros(3)
    plan = np.array([[1.5 * (k + 1), 0.0] for k in range(10)])  # 3 m/s
    ctrl.step(plan, 3.0, red, None, 0)
    flicker = ctrl.step(plan, 3.0, dark, None, 1_000_000_000)  # the light left the band's view
    assert flicker.reason == "red_light"
    near = ctrl.step(plan, 3.0, red, None, 1_500_000_000)  # 4.5 m driven of (3 + 1.5)^2 / 4, not a fresh 5.06
    assert near.reason == "red_light" and ctrl.stop_left == pytest.approx(0.5625)
    nearer = ctrl.step(plan, 3.0, red, None, 1_600_000_000)  # 0.26 m to go
    assert nearer.target_speed == pytest.approx(math.sqrt(2 * CFG.stop_decel * 0.2625))
    unheld = Controller(ControllerConfig(signal_hold=0.0))
    unheld.step(plan, 3.0, red, None, 0)
    assert unheld.step(plan, 3.0, dark, None, 1_000_000_000).reason == "cruise"
    with pytest.raises(ConfigError, match="controller.signal_hold=-1"):
        ControllerConfig(signal_hold=-1)


def test_after_standing_longer_than_a_red_phase_a_small_fall_of_the_red_light_output_ends_the_stop():
    # long10 route 0's first light (session 17): 1.00 at red, 0.88 at green, standing 0.7 m back
    plan = np.array([[0.2 * (k + 1), 0.0] for k in range(10)])
    s = 1_000_000_000
    ctrl = Controller(CFG)
    reasons = [ctrl.step(plan, 0.0, np.array([1.0, 0, 0]), None, k * s // 2).reason for k in range(2 * 15)]
    assert set(reasons) == {"red_light"}
    # green within the patience: 0.88 is over 0.6 of 1.00, the car keeps standing
    assert ctrl.step(plan, 0.0, np.array([0.88, 0, 0]), None, 15 * s).reason == "red_light"
    assert ctrl.step(plan, 0.0, np.array([0.88, 0, 0]), None, 18 * s).reason == "red_light"
    for k in range(36, 50):  # red again, to 25 s standing
        ctrl.step(plan, 0.0, np.array([1.0, 0, 0]), None, k * s // 2)
    # green after 25 s standing: the fall ends the stop (after signal_hold), and it stays ended
    later = [ctrl.step(plan, 0.2 * (k > 56), np.array([0.88, 0, 0]), None, k * s // 2).reason for k in range(50, 60)]
    assert later[0] == "red_light" and later[-1] == "cruise" and "red_light" not in later[later.index("cruise"):]
    # moving on, a fresh firing counts from the usual drop once the output has been under release
    # for signal_hold s
    ctrl.step(plan, 3.0, np.zeros(3), None, 31 * s)
    assert ctrl.red_light.drop == CFG.patience_drop
    ctrl.step(plan, 3.0, np.zeros(3), None, 33 * s)
    assert ctrl.red_light.drop == CFG.signal_drop
    with pytest.raises(ConfigError, match="controller.red_light_patience"):
        ControllerConfig(patience_drop=0.5)


def test_a_stand_well_before_the_line_ends_at_a_green_read_at_two_thirds_of_the_red_and_stays_ended():
    """`long10` route 3 (session 47): standing 3.7 m before the line, 0.99 at red and
    0.57-0.69 at green; at 0.6 of its peak the stop ended at 0.57 and fired again at 0.63."""
    phases = [(0.99, 0, 3), (0.80, 3, 4), (0.99, 4, 10), (0.57, 10, 13), (0.66, 13, 20)]  # a 1 s sag at red
    reasons = _stand_through(phases)
    assert {reasons[t] for t in reasons if t < 10} == {"red_light"}  # the sag at red keeps the stop
    assert reasons[11.0] == "red_light" and {reasons[t] for t in reasons if t >= 12} == {"cruise"}
    old = _stand_through(phases, ControllerConfig(signal_drop=0.6))
    assert old[12.5] == "cruise" and old[13.5] == "red_light"  # ended, and fired again


def _stand_through(phases: list[tuple], cfg: ControllerConfig = CFG) -> dict[float, str]:
    """The reasons of a car standing at a light whose output reads p from start to end s, for
    each (p, start, end[, reach]) in phases, every 0.5 s, with a plan straight on to `reach` m
    (2 if not given)."""
    ctrl, reasons = Controller(cfg), {}
    for p, start, end, *reach in phases:
        plan = np.array([[(reach or [2.0])[0] * (k + 1) / 10, 0.0] for k in range(10)])
        for k in range(int(2 * start), int(2 * end)):
            reasons[k / 2] = ctrl.step(plan, 0.0, np.array([p, 0, 0]), None, k * 500_000_000).reason
    return reasons


def test_after_the_patience_a_rise_of_the_red_light_output_keeps_the_stop_until_the_next_green():
    # long10 route 4's light (session 21), standing 0.7 m back: red 0.95, green 0.75, yellow 0.89
    # as the patience runs out (0.89 is under 0.95 of 0.95, but a rise), red 0.99, green 0.75
    reasons = _stand_through([(0.95, 0, 9), (0.75, 9, 19), (0.89, 19, 22), (0.99, 22, 37), (0.75, 37, 45)])
    assert {reasons[t] for t in reasons if t < 37} == {"red_light"}  # through yellow and red
    assert reasons[40.0] == "cruise"  # the green after ends it, signal_hold s on
    with pytest.raises(ConfigError, match="controller.patience_margin=1"):
        ControllerConfig(patience_margin=1)
    with pytest.raises(ConfigError, match="controller.patience_window=0"):
        ControllerConfig(patience_window=0)


def test_after_the_patience_a_green_ends_the_stop_though_the_car_first_stood_at_a_lower_green():
    # long10 route 0's first light (session 22): the car came to stand at green reading 0.80,
    # then read 1.00 at yellow and red, 0.87 at the next greens
    reasons = _stand_through([(0.80, 0, 6), (1.0, 6, 24), (0.87, 24, 34)])
    assert {reasons[t] for t in reasons if t < 24} == {"red_light"}
    assert reasons[27.0] == "cruise"


def test_after_the_patience_a_plan_that_goes_on_ends_the_stop_at_any_fall_of_the_output():
    # long10 route 7 (session 29), 0.6 m before the line: 1.00 at red with the plan ending
    # about 1.2 m ahead, 4.5 m at yellow, 0.95 at green with the plan ending 11 m ahead
    phases = [(1.0, 0, 12, 1.2), (0.95, 12, 22, 11.0), (1.0, 22, 25, 4.5), (1.0, 25, 40, 1.2), (0.95, 40, 50, 11.0)]
    reasons = _stand_through(phases)
    assert {reasons[t] for t in reasons if t < 40} == {"red_light"}  # the first green is within the patience
    assert reasons[43.0] == "cruise"  # the next ends it, signal_hold s on
    off = _stand_through(phases, ControllerConfig(patience_plan=0.0))
    assert {off[t] for t in off} == {"red_light"}  # 0.95 is not under patience_drop of 1.00
    # a plan that stops short of patience_plan (8.6 m at red 1.5 m back), or an output that rises
    # (the light turned yellow), keeps the stop
    short = _stand_through([(1.0, 0, 25, 1.2), (0.95, 25, 35, 8.6)])
    assert {short[t] for t in short} == {"red_light"}
    rise = _stand_through([(1.0, 0, 5, 1.2), (0.80, 5, 19, 1.2), (0.95, 19, 30, 11.0)])
    assert {rise[t] for t in rise if t < 24} == {"red_light"}  # 0.95 is over 0.80 + patience_margin
    assert rise[27.0] == "cruise"  # once the 0.80 readings are patience_window s behind
    with pytest.raises(ConfigError, match="controller.patience_plan=-1"):
        ControllerConfig(patience_plan=-1)


def test_a_red_light_stop_lasts_while_its_output_sags_and_ends_once_it_falls():
    # long10 route 1, light 2558: standing 4.7 m back at red, the output read 0.16-0.26 under
    # its 0.30 threshold; each end of the stop and fresh firing let the car creep, and it
    # crept past the line. With the release at half the threshold it stays
    cfg = ControllerConfig(red_light_threshold=0.3, signal_release=0.5, signal_drop=0.0)
    ctrl, sec = Controller(cfg), 1_000_000_000
    assert ctrl.step(STRAIGHT, 0.0, np.array([0.4, 0, 0]), None, 0).reason == "red_light"
    assert all(ctrl.step(STRAIGHT, 0.0, np.array([0.2, 0, 0]), None, k * sec).reason == "red_light"
               for k in range(1, 20))
    assert ctrl.step(STRAIGHT, 0.0, np.array([0.1, 0, 0]), None, 21 * sec).reason == "red_light"  # held 2 s
    assert ctrl.step(STRAIGHT, 0.0, np.array([0.1, 0, 0]), None, 22 * sec).reason == "cruise"
    # a sagging output does not start a stop, and without the release it does not keep one
    assert Controller(cfg).step(STRAIGHT, 3.0, np.array([0.2, 0, 0]), None, 0).reason == "cruise"
    # smoke_0 with 4c2ae314: 0.35-0.38 at red, 0.21 at green; the default release (3/4) lets green go
    shipped = Controller(ControllerConfig(red_light_threshold=0.35))
    shipped.step(STRAIGHT, 0.0, np.array([0.37, 0, 0]), None, 0)
    assert shipped.step(STRAIGHT, 0.0, np.array([0.3, 0, 0]), None, sec).reason == "red_light"
    assert shipped.step(STRAIGHT, 0.0, np.array([0.21, 0, 0]), None, 3 * sec).reason == "red_light"  # held 2 s
    assert shipped.step(STRAIGHT, 0.0, np.array([0.21, 0, 0]), None, 3 * sec + 1).reason == "cruise"
    plain = Controller(ControllerConfig(red_light_threshold=0.3, signal_release=1.0))
    plain.step(STRAIGHT, 0.0, np.array([0.4, 0, 0]), None, 0)
    assert plain.step(STRAIGHT, 0.0, np.array([0.2, 0, 0]), None, 3 * sec).reason == "cruise"
    with pytest.raises(ConfigError, match="controller.signal_release"):
        ControllerConfig(signal_release=0.0)


def test_a_red_light_stop_ends_when_its_output_falls_well_below_where_it_stood():
    # long10 route 1, light 2724, standing 1.7 m before the line: 0.97-0.98 at red, 0.38-0.40 at
    # green, over the 0.35 threshold; the car stood through four green phases
    ctrl, sec = Controller(ControllerConfig(red_light_threshold=0.35)), 1_000_000_000
    assert all(ctrl.step(STRAIGHT, 0.0, np.array([p, 0, 0]), None, k * sec).reason == "red_light"
               for k, p in enumerate([0.5, 0.9, 0.97, 0.98, 0.97]))
    assert ctrl.step(STRAIGHT, 0.0, np.array([0.39, 0, 0]), None, 6 * sec).reason == "red_light"  # held 2 s
    green = [ctrl.step(STRAIGHT, 0.0, np.array([0.39, 0, 0]), None, k * sec).reason for k in range(7, 12)]
    assert green == ["cruise"] * 5  # and 0.39 does not fire it again
    assert ctrl.step(STRAIGHT, 0.0, np.array([0.97, 0, 0]), None, 12 * sec).reason == "red_light"  # red again
    # once the output has been under the release for signal_hold s (the light left behind), the
    # threshold alone counts; a frame under it does not (`long10` route 6, session 19: standing
    # at green 0.26 for a frame, then 0.43, and the car stood through the green phase)
    later = Controller(ControllerConfig(red_light_threshold=0.35))
    later.step(STRAIGHT, 0.0, np.array([0.84, 0, 0]), None, 0)
    later.step(STRAIGHT, 0.0, np.array([0.26, 0, 0]), None, sec // 2)
    assert [later.step(STRAIGHT, 0.0, np.array([0.43, 0, 0]), None, k * sec).reason for k in (1, 2, 3)] == \
        ["red_light", "red_light", "cruise"]
    later.step(STRAIGHT, 3.0, np.array([0.05, 0, 0]), None, 4 * sec)
    later.step(STRAIGHT, 3.0, np.array([0.05, 0, 0]), None, 6 * sec)
    later.step(STRAIGHT, 3.0, np.array([0.05, 0, 0]), None, 19 * sec)  # commit_span past that light
    assert later.step(STRAIGHT, 3.0, np.array([0.4, 0, 0]), None, 20 * sec).reason == "red_light"
    # without the drop, it stands
    plain = Controller(ControllerConfig(red_light_threshold=0.35, signal_drop=0.0))
    plain.step(STRAIGHT, 0.0, np.array([0.97, 0, 0]), None, 0)
    assert all(plain.step(STRAIGHT, 0.0, np.array([0.39, 0, 0]), None, k * sec).reason == "red_light"
               for k in range(1, 10))
    with pytest.raises(ConfigError, match="controller.signal_drop"):
        ControllerConfig(signal_drop=1.0)


def test_obstacle_caps_speed_and_close_one_brakes_hard():
    far = Controller(CFG).step(STRAIGHT, 3.0, np.zeros(3), _tracks([[7.8, 0, 0, 4.5, 2]]), 0)  # 3 m apart
    assert far.reason == "obstacle" and far.target_speed < 3.5
    near = Controller(CFG).step(STRAIGHT, 4.0, np.zeros(3), _tracks([[4.5, 0, 0, 4.5, 2]]), 0)
    assert (near.reason, near.brake) == ("emergency", 1.0)
    # a pedestrian about to cross into the path blocks it in the prediction
    crossing = _tracks([[7.0, 4.0, -np.pi / 2, 0.6, 0.6]], velocity=[[0.0, -6.0]])
    assert Controller(CFG).step(STRAIGHT, 4.0, np.zeros(3), crossing, 0).s2 < 6.0


def test_a_mover_that_would_meet_the_car_where_it_stands_is_not_braked_for():
    """Cars crossing from the left at 6 m/s: one to reach where the car stands in 1 s, which
    braking cannot avoid (`meets_standing`), one to cross 9 m ahead, which it can."""
    at_car = _tracks([[2.0, 6.0, -np.pi / 2, 4.5, 2.0]], velocity=[[0.0, -6.0]])
    assert meets_standing(at_car.predicted_boxes(), CFG).tolist() == [True]
    drive_on = Controller(CFG).step(STRAIGHT, 4.0, np.zeros(3), at_car, 0)
    assert drive_on.reason == "cruise" and drive_on.s2 == pytest.approx(25.0)
    ahead = _tracks([[9.0, 6.0, -np.pi / 2, 4.5, 2.0]], velocity=[[0.0, -6.0]])
    assert meets_standing(ahead.predicted_boxes(), CFG).tolist() == [False]
    assert Controller(CFG).step(STRAIGHT, 4.0, np.zeros(3), ahead, 0).s2 < 6.0


def test_static_obstacles_in_the_path_cap_the_speed_and_those_beside_it_do_not():
    ahead = np.array([[8.1, 0.3], [8.1, 0.4]])
    beside = np.array([[8.1, 3.0], [-2.0, 0.0]])  # the next lane; behind the car
    c = Controller(CFG).step(STRAIGHT, 3.0, np.zeros(3), None, 0, ahead)
    reach = 8.1 - CFG.collision_buffer[0] / 2 - CFG.static_gap  # from the ego's front to static_gap before them
    assert c.reason == "obstacle" and c.s1 == c.s2 == pytest.approx(reach, abs=0.25)
    assert Controller(CFG).step(STRAIGHT, 3.0, np.zeros(3), None, 0, ahead - [2.0, 0]).reason == "emergency"
    free = Controller(CFG).step(STRAIGHT, 3.0, np.zeros(3), None, 0, beside)
    assert free.reason == "cruise" and free.s1 == pytest.approx(25.0)
    # a tracked agent farther than the static obstacle: the nearer rules
    both = Controller(CFG).step(STRAIGHT, 3.0, np.zeros(3), _tracks([[20.0, 0, 0, 4.5, 2]]), 0, ahead)
    assert both.s1 == pytest.approx(reach, abs=0.25)


def test_a_shifted_plan_moves_square_to_itself_from_nothing_at_the_car():
    moved = shifted(STRAIGHT, 1.0, 4.0)
    assert moved[:, 0] == pytest.approx(STRAIGHT[:, 0])
    assert moved[:, 1] == pytest.approx([0.5, 1.0] + [1.0] * 8)  # 2 m along: half of it
    assert shifted(STRAIGHT, -1.0, 4.0)[-1, 1] == pytest.approx(-1.0)


def test_a_car_blocked_by_a_parked_car_steers_around_it_after_standing_and_not_before():
    # a parked car's side, 1.2 m right of the plan's line, 5-9.5 m ahead: in the 2.3 m swept box
    parked = np.array([[x, y] for x in np.arange(5.0, 9.6, 0.25) for y in (-0.2, -1.2, -2.1)])
    ctrl = Controller(NUDGE)
    step = lambda k, static, plan=STRAIGHT, v=0.0: ctrl.step(plan, v, np.zeros(3), None, k, static)  # noqa: E731
    first = step(0, parked)
    assert first.reason == "obstacle" and first.target_speed == 0.0  # 5 m ahead, 2.5 m kept: blocked
    assert step(2_000_000_000, parked).reason == "obstacle"  # stood 2 s
    around = step(3_000_000_000, parked)
    assert around.reason == "nudge" and around.steer > 0 and 0 < around.target_speed <= CFG.nudge_speed
    assert ctrl.nudge.offset == pytest.approx(1.5)  # 1 m clears 1.15 - 0.2 m, and two steps more
    # the learnt plan turning back to the kerb changes nothing: the nudge drives straight on
    back = step(3_500_000_000, parked, TURNED_BACK, 1.0)
    assert back.reason == "nudge" and back.steer > 0 and ctrl.nudge.offset == pytest.approx(1.5)
    # turned out, the car sees the parked car further right: a smaller offset frees the way
    out = step(3_750_000_000, parked - [0.0, 0.5], TURNED_BACK, 1.0)
    assert out.reason == "nudge" and ctrl.nudge.offset == pytest.approx(1.0)
    # while the learnt plan stays blocked, a nudge lasts nudge_clear m and a car length: 15 m
    # at 1.5 m/s is 10 s
    assert step(12_500_000_000, parked - [0.0, 0.5], TURNED_BACK, 1.5).reason == "nudge"
    assert step(14_500_000_000, parked - [0.0, 0.5], TURNED_BACK, 1.5).reason != "nudge"
    # a nudge ends as soon as the learnt plan is free again: past a broken-down car at a
    # light's line, straight on ran into the junction's corner (`long10` route 3, session 20)
    ctrl = Controller(NUDGE)
    assert [step(k * 1_000_000_000, parked).reason for k in range(4)][-1] == "nudge"
    assert step(4_000_000_000, parked, TURNED_BACK, 1.0).reason == "nudge"  # still in its way
    passed = step(4_500_000_000, np.array([[-2.0, -2.0]]), TURNED_BACK, 1.0)
    assert passed.reason == "cruise" and ctrl.nudge.left is None and ctrl.nudge.offset == 0.0
    assert passed.steer < 0  # the learnt plan's turn back to the lane, not straight on
    # a crossing pedestrian that walks on within nudge_after is waited for, not driven around
    ctrl = Controller(NUDGE)
    step(0, np.array([[6.0, 0.0]]))
    assert step(2_000_000_000, np.array([[6.0, -2.5]])).reason == "cruise"
    back = step(3_500_000_000, np.array([[6.0, 0.0]]))
    assert back.reason != "nudge" and back.s1 == pytest.approx(1.0, abs=0.25) and ctrl.nudge.left is None
    with pytest.raises(ConfigError, match="controller.nudge"):
        ControllerConfig(nudge_clear=0)


def test_in_a_turn_the_nudge_shifts_the_learnt_plan_instead_of_driving_straight_on():
    # the plan turns left (its end 31 degrees off) past a pole 5 m ahead, 0.6 m right of it:
    # straight on would leave the road (`long10` routes 0 and 1 in session 12)
    turn = np.stack([np.arange(1, 11) * 2.0, np.arange(1, 11) ** 2 * 0.12], 1)
    pole = np.array([[5.0, 0.1]])
    # the turn is not put off: below, going straight on 1 m first would free the plan of the pole on
    # its inside (`test_a_turn_blocked_by_a_pole_on_its_inside_is_put_off_by_going_straight_on_first`)
    ctrl = Controller(ControllerConfig(nudge_after=3.0, late_turn_max=0.0))
    step = lambda k, plan=turn: ctrl.step(plan, 0.0, np.zeros(3), None, k * 1_000_000_000, pole)  # noqa: E731
    assert [step(k).reason for k in range(3)] == ["obstacle"] * 3
    around = step(3)
    assert around.reason == "nudge" and ctrl.nudge.turning and 0 < ctrl.nudge.offset <= CFG.nudge_max
    assert around.steer > Controller(NUDGE).step(turn, 1.0, np.zeros(3), None, 0).steer > 0  # the plan's turn, and more
    # the next step drives the plan it gets then, shifted by the same side
    later = np.stack([np.arange(1, 11) * 2.0, np.arange(1, 11) ** 2 * 0.1], 1)
    assert step(4, later).reason == "nudge" and ctrl.nudge.offset > 0
    # standing with its side shut (a pole now 1 m left of the plan, 4.5 m ahead: 1.5 m left
    # does not clear it), the nudge ends; the car never moved, so its stand still counts and
    # the next nudge, at once, takes the other side
    shut = np.array([[4.5, 1.5]])
    ctrl.step(later, 0.0, np.zeros(3), None, 6 * 1_000_000_000, shut)
    assert ctrl.nudge.left is None
    assert ctrl.step(later, 0.0, np.zeros(3), None, 7 * 1_000_000_000, shut).reason == "nudge"
    assert ctrl.nudge.offset < 0
    # had it moved on the nudge, the stand where its side shut counts afresh: nudge_after
    ctrl = Controller(ControllerConfig(nudge_after=3.0, late_turn_max=0.0))
    assert [step(k).reason for k in range(4)][-1] == "nudge"
    ctrl.step(later, 1.0, np.zeros(3), None, int(5.9 * S), pole)
    ctrl.step(later, 0.0, np.zeros(3), None, 6 * S, shut)
    again = [ctrl.step(later, 0.0, np.zeros(3), None, k * 1_000_000_000, shut) for k in range(7, 11)]
    assert [c.reason for c in again[:2]] == ["obstacle"] * 2 and again[-1].reason == "nudge"
    assert ctrl.nudge.offset < 0
    # with nudge_turns off the car waits in a turn
    ctrl = Controller(ControllerConfig(nudge_after=3.0, nudge_turns=False))
    assert all(step(k).reason != "nudge" for k in range(6)) and ctrl.nudge.left is None


def test_a_car_blocked_in_its_lane_waits_a_red_phase_then_passes_it_on_the_overtaking_side():
    # a car standing in the lane, 6-10.5 m ahead and 1.9 m wide: the ego needs about 2.3 m to pass
    lead = np.array([[x, y] for x in np.arange(6.0, 10.6, 0.25) for y in (-0.9, 0.0, 0.9)])
    plan = STRAIGHT + [0.0, -0.1]  # its end 0.1 m right: `long10` route 3's lay 0.0 m right
    for cfg, static, side in ((CFG, lead, 1.0), (ControllerConfig(pass_side=-1.0), lead, -1.0),
                              (CFG, np.vstack([lead, [[x, 3.0] for x in range(1, 20)]]), -1.0)):  # a wall on the left
        ctrl = Controller(cfg)
        waits = [ctrl.step(plan, 0.0, np.zeros(3), None, k * 1_000_000_000, static) for k in range(31)]
        assert all(c.reason != "nudge" for c in waits[:30])  # a queue at a light
        passing = waits[-1]
        assert passing.reason == "nudge" and passing.steer * side > 0
        assert 2.3 <= ctrl.nudge.offset * side <= CFG.pass_max
    with pytest.raises(ConfigError, match="controller.pass_side"):
        ControllerConfig(pass_side=0.0)
    # one 0.8 m left of the lane's centre, which 1.5 m to the right would clear: a nudge takes
    # the overtaking side only (the LiDAR sees no kerb), so it is passed on the left after pass_after
    queued = lead + [0.0, 0.8]
    ctrl = Controller(CFG)
    waits = [ctrl.step(STRAIGHT, 0.0, np.zeros(3), None, k * 1_000_000_000, queued) for k in range(31)]
    assert all(c.reason != "nudge" for c in waits[:30]) and waits[-1].reason == "nudge"
    assert ctrl.nudge.offset >= 2.85  # 1.7 m left of the line and half the swept box
    with pytest.raises(ConfigError, match="controller.pass"):
        ControllerConfig(pass_max=1.0)


def test_a_nudge_keeps_to_the_heading_it_began_with_by_the_compass():
    parked = np.array([[x, y] for x in np.arange(5.0, 9.6, 0.25) for y in (-0.2, -1.2, -2.1)])
    for yaw, turn_back in ((None, False), (0.6, True)):
        ctrl = Controller(NUDGE)
        for k in range(4):  # stood 3 s, then nudges at compass 0
            c = ctrl.step(STRAIGHT, 0.0, np.zeros(3), None, k * 1_000_000_000, parked, 0.0 if yaw else None)
        assert c.reason == "nudge" and c.steer > 0
        # turned 0.6 rad left, past the parked car, with the learnt plan turning back into a pole:
        # back to the start's heading, or straight on without a compass
        pole = np.array([[8.0, -2.0]])
        out = ctrl.step(TURNED_BACK, 1.5, np.zeros(3), None, 4_000_000_000, pole, yaw)
        assert out.reason == "nudge" and (out.steer < -0.3 if turn_back else out.steer == pytest.approx(0.0, abs=1e-6))


def test_stop_sign_stops_then_proceeds():
    ctrl = Controller(CFG)
    sign = np.array([0.0, 0.9, 0.0])
    assert ctrl.step(STRAIGHT, 3.0, sign, None, 0).reason == "stop_sign"
    there = ctrl.step(STRAIGHT, 3.0, sign, None, 2_700_000_000)  # 8.1 m driven
    assert (there.reason, there.target_speed, there.brake) == ("stop_sign", 0.0, 1.0)
    assert ctrl.step(STRAIGHT, 0.0, sign, None, 2_500_000_000).reason == "stop_sign"
    assert ctrl.step(STRAIGHT, 0.0, sign, None, 3_600_000_000).reason == "cruise"  # stood 1.1 s
    assert ctrl.step(STRAIGHT, 2.0, sign, None, 3_700_000_000).reason == "cruise"  # cleared
    # out of view for less than signal_hold: the same sign, still cleared
    assert ctrl.step(STRAIGHT, 2.0, np.zeros(3), None, 4_700_000_000).reason == "cruise"
    assert ctrl.step(STRAIGHT, 2.0, sign, None, 4_800_000_000).reason == "cruise"
    # out of view for longer: the next sign stops the car again
    ctrl.step(STRAIGHT, 2.0, np.zeros(3), None, 6_900_000_000)
    assert ctrl.step(STRAIGHT, 2.0, sign, None, 7_000_000_000).reason == "stop_sign"


def test_a_stand_short_of_a_stop_sign_s_line_does_not_count_as_its_stop():
    # `long10` route 5 (session 18): the output fired at 3.6 m/s, where the expert's stop
    # stands the car 6.6 m on; the learnt plan stood it after 2 m, outside the stop zone
    ctrl, sign, s = Controller(CFG), np.array([0.0, 0.9, 0.0]), 1_000_000_000
    ctrl.step(STRAIGHT, 3.6, sign, None, 0)
    ctrl.step(STRAIGHT * 0.05, 2.0, sign, None, s // 2)  # 1 m on, the plan stopping
    ctrl.step(STRAIGHT * 0.05, 2.0, sign, None, s)  # 2 m
    short = [ctrl.step(STRAIGHT * 0.05, 0.0, sign, None, s + k * s // 2) for k in range(1, 6)]
    assert {c.reason for c in short} == {"stop_sign"} and ctrl.stop_sign_pending  # stood 2.5 s: no stop yet
    assert ctrl.stop_left == pytest.approx(6.0)
    # the plan moves on at 1 m/s: the ramp lets the car on to 8 m from the firing, and stops it there
    on = [ctrl.step(STRAIGHT * 0.25, 1.0, sign, None, 4 * s + k * s) for k in range(7)]  # 6.5 m
    assert on[0].reason == "stop_sign" and on[0].target_speed == pytest.approx(1.0)
    assert on[-1].target_speed == 0.0 and ctrl.stop_left == 0.0
    assert ctrl.step(STRAIGHT * 0.25, 0.0, sign, None, 11 * s).reason == "stop_sign"
    assert ctrl.step(STRAIGHT * 0.25, 0.0, sign, None, 12 * s + s // 10).reason == "cruise"  # stood 1.1 s there
    # `long10` route 4 (session 41): fired at 2.3 m/s, where the expert's stop from that speed
    # is 3.6 m on, and stood for a crossing car 2.6 m on; the line is about 8 m on whatever the
    # speed, so that stand does not count either, and one 6.1 m on (1.9 m left) does
    slow = Controller(CFG)
    slow.step(STRAIGHT, 2.3, sign, None, 0)
    slow.step(STRAIGHT, 2.3, sign, None, 1_130_000_000)  # 2.6 m
    assert slow.step(STRAIGHT, 0.0, sign, None, 2 * s).reason == "stop_sign"
    assert slow.step(STRAIGHT, 0.0, sign, None, 3 * s + s // 10).reason == "stop_sign"
    assert slow.stop_sign_pending and slow.stop_left == pytest.approx(5.4, abs=0.01)
    slow.step(STRAIGHT, 1.0, sign, None, 4 * s)
    slow.step(STRAIGHT, 1.0, sign, None, 7 * s + s // 2)  # 3.5 m more: 1.9 m still to go
    assert slow.step(STRAIGHT, 0.0, sign, None, 8 * s).reason == "stop_sign" and slow.stop_left == 0.0
    assert slow.step(STRAIGHT, 0.0, sign, None, 9 * s + s // 10).reason == "cruise"
    assert not slow.stop_sign_pending
    with pytest.raises(ConfigError, match="controller.stop_sign_slack"):
        ControllerConfig(stop_sign_slack=-1.0)


def test_a_seen_stop_sign_stops_the_car_though_its_output_drops():
    ctrl, sign, gone = Controller(CFG), np.array([0.0, 0.9, 0.0]), np.zeros(3)
    ctrl.step(STRAIGHT, 3.0, sign, None, 0)
    for k in range(1, 7):  # 3 s without the sign in view: it still stops, 6 m on
        c = ctrl.step(STRAIGHT, 3.0 if k < 5 else 0.0, gone, None, k * 500_000_000)
        assert c.reason == "stop_sign"
    assert c.target_speed == 0.0
    assert ctrl.step(STRAIGHT, 0.0, gone, None, 3_600_000_000).reason == "cruise"  # stood 1.1 s


def test_a_stop_sign_glimpse_under_stop_sign_confirm_stops_nothing_once_it_falls():
    # `long10` route 1 (session 43): 0.25-0.47 for a frame or two before a junction with no
    # sign stood the car 3.3 m inside it; a stop sign's firing reads 0.99-1.00 within its run
    ctrl, s = Controller(CFG), 50_000_000  # a frame
    glimpse, weak, gone = np.array([0.0, 0.6, 0.0]), np.array([0.0, 0.4, 0.0]), np.array([0.0, 0.1, 0.0])
    assert ctrl.step(STRAIGHT, 3.0, glimpse, None, 0).reason == "stop_sign"
    for k in range(1, 6):  # under the threshold for 0.2 s, less than stop_sign_glimpse: the same firing
        assert ctrl.step(STRAIGHT, 3.0, gone, None, k * s).reason == "stop_sign"
    assert ctrl.step(STRAIGHT, 3.0, gone, None, 6 * s).reason == "cruise" and ctrl.stop_left is None
    # still held as seen, but under the threshold: no stop until it fires again
    assert ctrl.step(STRAIGHT, 3.0, weak, None, 7 * s).reason == "cruise"
    assert ctrl.step(STRAIGHT, 3.0, glimpse, None, 8 * s).reason == "stop_sign"
    assert ctrl.stop_left == pytest.approx(CFG.stop_distance)  # a stop of its own, from here
    # a sign: it reaches stop_sign_confirm, and then stops the car whatever the output does
    assert ctrl.step(STRAIGHT, 3.0, np.array([0.0, 0.95, 0.0]), None, 9 * s).reason == "stop_sign"
    assert all(ctrl.step(STRAIGHT, 3.0, gone, None, k * s).reason == "stop_sign" for k in range(10, 40))
    for confirm, glimpse_s in ((0.0, 0.25), (0.75, 10.0)):  # off: every firing stops the car
        off = Controller(ControllerConfig(stop_sign_confirm=confirm, stop_sign_glimpse=glimpse_s))
        off.step(STRAIGHT, 3.0, glimpse, None, 0)
        assert all(off.step(STRAIGHT, 3.0, gone, None, k * s).reason == "stop_sign" for k in range(1, 40))
    with pytest.raises(ConfigError, match="controller.stop_sign_confirm"):
        ControllerConfig(stop_sign_confirm=1.5)
    with pytest.raises(ConfigError, match="controller.stop_sign_glimpse"):
        ControllerConfig(stop_sign_glimpse=-0.1)


def test_bad_plan_is_rejected():
    with pytest.raises(ValueError, match=r"shape \(10,\)"):
        Controller(CFG).step(np.zeros(10), 0.0, np.zeros(3), None, 0)
    with pytest.raises(ValueError, match="NaN"):
        Controller(CFG).step(np.full((10, 2), np.nan), 0.0, np.zeros(3), None, 0)


def test_box_corners():
    corners = box_corners(np.array([[1.0, 2.0, np.pi / 2, 4.0, 2.0]]))[0]
    assert corners == pytest.approx(np.array([[0.0, 4.0], [0.0, 0.0], [2.0, 0.0], [2.0, 4.0]]))


def test_point_box_gap_is_the_larger_of_the_gaps_along_and_across_a_box():
    box = np.array([[1.0, 2.0, np.pi / 2, 4.0, 2.0]])  # 4 m along y, 2 m along x
    gaps = point_box_gap(np.array([[1.0, 2.0], [1.0, 5.0], [3.0, 2.0], [3.0, 5.0], [2.0, 4.0]]), box)
    assert gaps.shape == (1, 5) and gaps[0] == pytest.approx([-1.0, 1.0, 1.0, 1.0, 0.0])


def test_the_nudge_counts_only_the_time_stood_blocked_while_no_red_light_holds_the_car():
    # a car 0.8 m right of the lane's centre at a light's line, which a nudge of 1.5 m clears
    # (`long10` route 3's broken-down car): red for 15 s of each 28 (held 2 s more), 11 s of green
    car = np.array([[x, y] for x in np.arange(6.0, 10.6, 0.25) for y in (-1.7, -0.8, 0.1)])
    ctrl = Controller(CFG)
    red = np.array([0.9, 0.0, 0.0])
    step = lambda k: ctrl.step(STRAIGHT, 0.0, red if k % 28 < 15 else np.zeros(3), None, k * 1_000_000_000, car)  # noqa: E731
    reasons = [step(k).reason for k in range(56)]
    assert reasons[0] == "red_light" and reasons[20] == "obstacle"
    assert "nudge" not in reasons[:55]  # 11 s of green in each cycle: 22 s at the end of the second
    assert reasons[55] == "nudge" and ctrl.nudge.offset > 0


def test_in_a_turn_the_nudge_may_pass_a_broken_down_car_after_pass_after():
    # a left-turning plan (its end 31 degrees off) into a car standing across it 6-10.5 m
    # ahead (`long10` route 7): 1.5 m does not clear it, a lane does
    turn = np.stack([np.arange(1, 11) * 2.0, np.arange(1, 11) ** 2 * 0.12], 1)
    car = np.array([[x, y] for x in np.arange(6.0, 10.6, 0.25) for y in np.arange(-1.0, 2.0, 0.5)])
    ctrl = Controller(CFG)
    step = lambda k: ctrl.step(turn, 0.0, np.zeros(3), None, k * 1_000_000_000, car)  # noqa: E731
    waits = [step(k).reason for k in range(int(CFG.pass_after))]
    assert "nudge" not in waits and ctrl.nudge.left is None  # at nudge_after no 1.5 m shift frees it
    passing = step(int(CFG.pass_after))
    assert passing.reason == "nudge" and ctrl.nudge.turning and CFG.nudge_max < abs(ctrl.nudge.offset) <= CFG.pass_max


def test_a_nudge_that_its_side_shuts_at_once_leaves_the_stands_count_to_go_on_to_a_pass():
    """`long10` route 1 (repetition 1, session 49): standing on the grass 0.5 m behind a box
    after a wide left turn, the car found a 1.5 m shift free for a frame every 22 s, and the
    next frame nothing on that side; each such nudge restarted the count, so the pass after
    30 s came only after 190 s. A car that never moved has stood blocked all along."""
    turn = np.stack([np.arange(1, 11) * 2.0, np.arange(1, 11) ** 2 * 0.12], 1)
    car = np.array([[x, y] for x in np.arange(6.0, 10.6, 0.25) for y in np.arange(-1.0, 2.0, 0.5)])
    short = car[car[:, 0] > 9.0]  # for a frame the LiDAR sees less of it: 1.5 m left frees the way
    ctrl = Controller(CFG)
    step = lambda k, static: ctrl.step(turn, 0.0, np.zeros(3), None, k * S, static)  # noqa: E731
    assert {step(k, car).reason for k in range(int(CFG.nudge_after))} == {"obstacle"}
    assert step(int(CFG.nudge_after), short).reason == "nudge" and abs(ctrl.nudge.offset) <= CFG.nudge_max
    reasons = [step(k, car).reason for k in range(int(CFG.nudge_after) + 1, int(CFG.pass_after) + 2)]
    assert reasons[0] == "obstacle"  # the next frame its side is shut: that nudge ends
    # pass_after s after the stand began, not after that nudge: a lane's shift passes it
    assert reasons[-1] == "nudge" and CFG.nudge_max < abs(ctrl.nudge.offset) <= CFG.pass_max


def test_a_standing_car_moves_off_only_once_its_free_distance_reaches_start_gap():
    # standing at the edge of a parked car's gap, the free distance flips between 0 and a
    # sweep step or two as LiDAR cells come and go (`long10` routes 3 and 7: throttle pulses)
    parked = np.array([[x, 0.0] for x in np.arange(5.1, 6.5, 0.25)])  # the 5 m box free 2.5 m, 0 past the gap
    for edge, speed in ((0.0, 0.0), (0.25, 0.0), (0.5, 0.15), (0.75, 0.0)):  # a standing car's speed reads to 0.14
        c = Controller(CFG).step(STRAIGHT, speed, np.zeros(3), None, 0, parked + [edge, 0.0])
        assert c.s1 == pytest.approx(edge) and c.reason == "obstacle" and c.throttle == 0.0 and c.brake == 1.0
    go = Controller(CFG).step(STRAIGHT, 0.0, np.zeros(3), None, 0, parked + [1.0, 0.0])
    assert go.reason == "cruise" and go.throttle > 0
    rolling = Controller(CFG).step(STRAIGHT, 0.5, np.zeros(3), None, 0, parked + [0.5, 0.0])
    assert rolling.reason == "obstacle" and 0 < rolling.target_speed == pytest.approx(rolling.safe_speed)
    with pytest.raises(ConfigError, match="controller.start_gap"):
        ControllerConfig(start_gap=-1.0)


def test_a_turn_blocked_by_a_pole_on_its_inside_is_put_off_by_going_straight_on_first():
    # standing in a right turn with the light's pole 0.6 m ahead of the front right corner and
    # 0.75 m right of it, the learnt plan's turn sweeps the pole (`long10` routes 6 and 8 stood
    # there for good, session 22); 1 m straight on first frees the plan moved on by it
    s = np.arange(1, 11) * 1.5
    right = np.stack([8 * np.sin(s / 8), -8 * (1 - np.cos(s / 8))], 1)  # an 8 m radius right turn
    pole = np.array([[2.9, -1.7]])
    ctrl = Controller(CFG)

    def step(t, static, v=0.0, red=0.0):
        return ctrl.step(right, v, np.array([red, 0.0, 0.0]), None, int(t * 1e9), static, 0.0)

    assert [step(t, pole).reason for t in (0.0, 1.0)] == ["obstacle"] * 2
    late = step(2.0, pole)  # stood blocked late_turn_after
    assert late.reason == "nudge" and ctrl.nudge.late_least == 1.0 and 0 < late.target_speed <= CFG.nudge_speed
    assert late.steer == pytest.approx(0.0, abs=1e-6)  # straight on, not the plan's turn
    # 0.5 m on the learnt plan is free, but a plan free once is not free for good: on to 1 m first
    for t, gone in ((2.25, 0.25), (2.5, 0.5), (2.75, 0.75)):
        on = step(t, pole - [gone, 0.0], 1.0)
        assert on.reason == "nudge" and on.steer == pytest.approx(0.0, abs=1e-6)
    turns = step(3.0, pole - [1.0, 0.0], 1.0)
    assert turns.reason == "cruise" and turns.steer < 0 and not ctrl.nudge.active
    # blocked again 1 m on (a plan that still cuts the turn): on straight, up to late_turn_max
    ctrl = Controller(CFG)
    for t in (0.0, 1.0, 2.0):
        step(t, pole)
    blocked = np.array([[x, -1.7] for x in np.arange(2.9, 20.0, 0.25)])  # a wall along the turn's inside
    ks = np.arange(1, 30)
    reasons = [step(2.0 + 0.25 * k, blocked - [0.25 * k, 0.0], 1.0).reason for k in ks]
    assert reasons[:19] == ["nudge"] * 19 and reasons[19] != "nudge"  # 5 m at 1 m/s, then it stops trying
    # at a red light the stand does not count: no turn is put off into the junction
    ctrl = Controller(CFG)
    assert {step(t, pole, red=0.9).reason for t in np.arange(0.0, 10.0, 0.5)} == {"red_light"}
    assert not ctrl.nudge.active
    # a car standing across the turn's exit: going on first frees nothing, the car waits
    across = np.array([[x, y] for x in np.arange(5.0, 10.01, 0.25) for y in np.arange(-6.0, -2.49, 0.5)])
    ctrl = Controller(CFG)
    assert {step(t, across).reason for t in np.arange(0.0, CFG.nudge_after, 0.5)} == {"obstacle"}
    assert not ctrl.nudge.active
    with pytest.raises(ConfigError, match="controller.late_turn"):
        ControllerConfig(late_turn_after=CFG.nudge_after + 1)


def test_a_pole_inside_the_buffers_margin_at_the_cars_side_blocks_a_turn_into_it_not_straight_on():
    # `long10` route 6 (sessions 23 and 26) stood with a light pole 0.17 m off its right side,
    # inside the swept box's 0.2 m margin: with the box nothing was free, not even straight on
    side = CFG.ego_size[1] / 2 + 0.17
    pole = np.array([[1.8, -side]])  # by the front right corner
    s = np.arange(1, 11) * 1.5
    right = np.stack([8 * np.sin(s / 8), -8 * (1 - np.cos(s / 8))], 1)
    straight = Controller(CFG).step(STRAIGHT, 0.0, np.zeros(3), None, 0, pole)
    assert straight.reason == "cruise" and straight.s1 == pytest.approx(CFG.sweep_distance)
    turning = Controller(CFG).step(right, 0.0, np.zeros(3), None, 0, pole)
    assert turning.reason == "obstacle" and turning.s1 == 0.0
    # the same offset farther on is in the margin of the box swept there: it blocks as before
    ahead = np.array([[12.0, side]])
    assert Controller(CFG).step(STRAIGHT, 0.0, np.zeros(3), None, 0, ahead).s1 < CFG.sweep_distance
    with pytest.raises(ConfigError, match="controller.ego_size"):
        ControllerConfig(ego_size=(5.5, 1.9))


def _drive_past(ctrl: Controller, obstacle: np.ndarray, seconds: float) -> tuple[list, bool]:
    """Close the loop: the vehicle model (`sim_client.vehicle`) at 20 Hz under `ctrl`, from
    standing at the origin heading +x, with a world-fixed straight plan along +x and the
    LiDAR's points on the faces of `obstacle` (a world box [x, y, yaw, length, width]) that
    face the car. Returns the car's poses and whether its body ever touched the box."""
    from sim_client import vehicle

    x, y, yaw, length, width = obstacle
    along = np.arange(-length / 2, length / 2 + 1e-9, 0.25)
    across = np.arange(-width / 2, width / 2 + 1e-9, 0.25)
    faces = np.vstack([np.column_stack([np.full_like(across, -length / 2), across]),  # its back
                       np.column_stack([along, np.full_like(along, width / 2)])])  # its left side
    c, s = math.cos(yaw), math.sin(yaw)
    points = faces @ np.array([[c, s], [-s, c]]) + [x, y]
    plan = STRAIGHT
    params, car = vehicle.VehicleParams(), vehicle.VehicleState(0.0, 0.0, 0.0)
    poses, touched = [], False
    for k in range(int(seconds / vehicle.DT)):
        waypoints = to_frame(plan + [car.x, 0.0], car.x, car.y, car.yaw)  # the lane's line, from abreast of the car on
        seen = to_frame(points, car.x, car.y, car.yaw)
        control = ctrl.step(waypoints, car.speed, np.zeros(3), None, k * 50_000_000, seen, car.yaw)
        car = vehicle.step(car, control.steer, control.throttle, control.brake, params)
        poses.append((car.x, car.y, car.yaw))
        touched |= bool(boxes_overlap(np.array([car.box(params)]), obstacle[None])[0, 0])
    return poses, touched


def test_a_pass_begun_close_behind_a_broken_down_car_steers_as_hard_as_it_must_and_clears_it(monkeypatch):
    # `long10` route 3, repetition 3 (session 35): the car stood 3.3 m behind a broken-down car
    # askew in its lane, 0.4 m left of the car's line; the pass's plan went 3.5 m left within
    # 4 m, its sweep was free, and the car, at full lock for 1 m and less after, met the car's
    # corner. Here it stands 0.6 m left. Checked as driven (`driven`), that plan lags; a
    # steeper one, driven at full lock for longer, clears it
    broken_down = np.array([8.35, 0.6, math.radians(2.4), 4.5, 1.9])
    cfg = ControllerConfig(nudge_after=3.0, pass_after=3.0)
    poses, touched = _drive_past(Controller(cfg), broken_down, 16.0)
    assert not touched
    assert poses[-1][0] > broken_down[0] + 10.0 and abs(poses[-1][1]) < 0.5  # past it and back in its lane
    assert max(y for _, y, _ in poses) < 4.0  # within the next lane

    # as before session 36: the plan swept, not the path the car drives on it, and one ramp
    monkeypatch.setattr(controller, "driven", lambda w, speed, cfg, distance=None: path_samples(
        w, cfg.sweep_step, cfg.sweep_distance if distance is None else distance))
    monkeypatch.setattr(controller.Nudge, "RAMPS", np.array([1.0]))
    _, touched = _drive_past(Controller(cfg), broken_down, 16.0)
    assert touched


def test_the_driven_path_follows_a_straight_plan_and_lags_one_that_turns_harder_than_full_lock():
    on = driven(STRAIGHT, 1.5, CFG)
    assert on[:, 1] == pytest.approx(0.0) and on[-1, 3] == pytest.approx(CFG.sweep_distance)
    ahead = np.column_stack([np.arange(1.0, 15.0), np.zeros(14)])
    lagged = driven(shifted(ahead, 3.5, 4.0), 1.5, CFG)
    at_4 = lagged[np.argmin(np.abs(lagged[:, 0] - 4.0))]
    assert at_4[1] < 2.5  # 3.5 m planned there
    radius = CFG.wheelbase / math.tan(math.radians(CFG.max_steer_angle))
    assert np.abs(np.diff(lagged[:, 2])).max() <= CFG.sweep_step / radius + 1e-9  # at most full lock
    assert lagged[-1, 1] == pytest.approx(3.5, abs=0.1)  # and on the shifted line in the end


@pytest.mark.parametrize("step", [0.25, 0.3])
def test_the_nudge_tells_a_clear_plan_from_a_short_sweep_as_the_whole_sweep_would(step):
    cfg = ControllerConfig(sweep_step=step)
    nudge = controller.Nudge(cfg)
    assert nudge.clear_distance < cfg.sweep_distance
    rng = np.random.default_rng(1)
    ahead = np.column_stack([np.arange(1.0, 15.0), np.zeros(14)])
    seen = set()
    for _ in range(300):
        plan = shifted(ahead, rng.uniform(-3.0, 3.0), rng.uniform(1.0, 4.0))
        static = np.column_stack([rng.uniform(0.0, 20.0, 3), rng.uniform(-3.0, 3.0, 3)])
        whole = controller.static_free(path_samples(plan, step, cfg.sweep_distance), static, cfg) >= cfg.nudge_clear
        assert nudge.clear(plan, static) == whole
        path = driven(plan, cfg.nudge_speed, cfg)
        short = driven(plan, cfg.nudge_speed, cfg, nudge.clear_distance)
        assert np.array_equal(short, path[:len(short)])
        seen.add(whole)
    assert seen == {True, False}
