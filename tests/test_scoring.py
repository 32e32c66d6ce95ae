import json

import numpy as np
import pytest

from sim_client.scoring import (
    STATUS_BLOCKED,
    STATUS_COMPLETED,
    STATUS_DEVIATED,
    STATUS_TIMEOUT,
    RouteScorer,
    StepReport,
    global_record,
    results,
)

ROUTE = np.column_stack([np.arange(0, 101.0), np.zeros(101)])  # 100 m, 1 m points, along +x


def drive(scorer, xs, dt=0.05, speed=4.0, events=None):
    """Step the ego through x positions; `events` maps step index -> StepReport fields."""
    status, prev = None, xs[0]
    for i, x in enumerate(xs):
        fields = dict((events or {}).get(i, {}))
        report = StepReport(time=scorer.time + dt if i else scorer.time, position=(x, fields.pop("y", 0.0)),
                            speed=fields.pop("speed", speed), distance=abs(x - prev), **fields)
        prev = x
        status = scorer.step(report)
        if status:
            break
    return status


def test_clean_drive_scores_100():
    s = RouteScorer(ROUTE, "r0")
    assert drive(s, np.arange(0, 101, 0.2)) == STATUS_COMPLETED
    rec = s.record(0, 1.0)
    assert rec["scores"] == {"score_composed": 100.0, "score_route": 100.0, "score_penalty": 1.0}
    assert rec["meta"]["route_length"] == pytest.approx(100.0)


def test_completion_counts_points_passed_in_order():
    s = RouteScorer(ROUTE, "r0")
    drive(s, np.arange(0, 40.1, 0.2))
    assert s.completion == pytest.approx(40.0, abs=1.0)
    s.step(StepReport(time=s.time + 0.05, position=(90.0, 0.0), speed=4.0))  # a jump is not a pass
    assert s.completion < 45


def test_timeout_is_length_based():
    s = RouteScorer(ROUTE, "r0")
    assert s.timeout == pytest.approx(0.8 * 100 + 5)
    status = drive(s, np.full(2000, 50.0), dt=0.05, speed=1.0)
    assert status == STATUS_TIMEOUT and s.record(0, 0)["infractions"]["route_timeout"]
    assert s.record(0, 0)["scores"]["score_route"] == pytest.approx(50.0, abs=1.0)


def test_blocked_after_180_s_below_0_1():
    s = RouteScorer(ROUTE * 10, "long")  # long enough not to time out first
    status = drive(s, np.full(int(181 / 0.05), 5.0), speed=0.05)
    assert status == STATUS_BLOCKED and s.time == pytest.approx(180.0, abs=0.1)


def test_deviation_over_30_m_ends_the_route():
    s = RouteScorer(ROUTE, "r0")
    assert drive(s, np.arange(0, 20, 0.5), events={30: {"y": 31.0}}) == STATUS_DEVIATED


@pytest.mark.parametrize("kind, key, factor", [("pedestrian", "collisions_pedestrian", 0.5),
                                               ("vehicle", "collisions_vehicle", 0.6),
                                               ("static", "collisions_layout", 0.65)])
def test_collisions_count_as_the_leaderboards_collision_test(kind, key, factor):
    s = RouteScorer(ROUTE, "r0")
    hits = {i: {"collisions": [(7, kind)]} for i in (10, 20, 100)}  # t = 0.5, 1.0, 5.0 s: one infraction
    hits[120] = {"collisions": [(7, kind)]}                           # t = 6 s, 5.5 s after it: a second
    hits[201] = {"collisions": [(8, kind)]}                          # another actor: a third
    drive(s, np.arange(0, 101, 0.2), events=hits)
    rec = s.record(0, 0)
    assert len(rec["infractions"][key]) == 3
    assert rec["scores"]["score_penalty"] == pytest.approx(factor ** 3)
    assert rec["scores"]["score_composed"] == pytest.approx(100 * factor ** 3)


def test_a_car_standing_against_a_prop_collides_once():
    s = RouteScorer(ROUTE, "r0")
    touching = {i: {"collisions": [(5, "static")]} for i in range(400)}  # 20 s in contact, standing at x = 10
    drive(s, np.full(400, 10.0), speed=0.0, events=touching)
    assert len(s.infractions["collisions_layout"]) == 1
    # driving on, the next prop 10 m further counts, even within 5 s of the first
    s = RouteScorer(ROUTE, "r0")
    drive(s, np.arange(0, 30, 0.2), events={10: {"collisions": [(5, "static")]}, 60: {"collisions": [(5, "static")]},
                                            70: {"collisions": [(6, "static")]}})
    assert len(s.infractions["collisions_layout"]) == 2  # t = 3 s: the same actor; t = 3.5 s, 12 m on: a new one


def test_red_light_and_stop_sign():
    s = RouteScorer(ROUTE, "r0")
    events = {50: {"red_lights": [3]}}
    events.update({i: {"stop_zone": 1} for i in range(100, 120)})          # drives through zone 1
    events.update({i: {"stop_zone": 2, "speed": 0.0 if i == 210 else 3.0} for i in range(200, 220)})  # stops in 2
    drive(s, np.arange(0, 101, 0.2), events=events)
    rec = s.record(0, 0)
    assert len(rec["infractions"]["red_light"]) == 1 and len(rec["infractions"]["stop_infraction"]) == 1
    assert "stop sign 1" in rec["infractions"]["stop_infraction"][0]
    assert rec["scores"]["score_penalty"] == pytest.approx(0.7 * 0.8)


def test_outside_route_lanes_scales_the_penalty():
    s = RouteScorer(ROUTE, "r0")
    outside = {i: {"in_route_lanes": False} for i in range(101, 151)}  # 50 steps of 0.2 m = 10 m
    drive(s, np.arange(0, 101, 0.2), events=outside)
    assert s.outside_lanes_percent == pytest.approx(10.0, abs=0.3)
    assert s.record(0, 0)["scores"]["score_penalty"] == pytest.approx(0.9, abs=0.003)


def test_global_record_and_results_layout():
    done, half = RouteScorer(ROUTE, "RouteScenario_0"), RouteScorer(ROUTE, "RouteScenario_1")
    drive(done, np.arange(0, 101, 0.2), events={10: {"collisions": [(1, "vehicle")]}})
    drive(half, np.full(2000, 50.0), speed=1.0)
    records = [done.record(0, 1.0), half.record(1, 1.0)]
    g = global_record(records)
    assert g["scores"]["score_route"] == pytest.approx((100 + 50) / 2, abs=0.6)
    assert g["scores"]["score_composed"] == pytest.approx((60 + 50) / 2, abs=0.6)
    km = (100 + 50) / 1000
    assert g["infractions"]["collisions_vehicle"] == pytest.approx(1 / km, rel=0.02)
    assert g["infractions"]["route_timeout"] == pytest.approx(1 / km, rel=0.02)
    out = json.loads(json.dumps(results([records, records])))
    assert set(out["_checkpoint"]) == {"global_record", "progress", "records"}
    rec = out["_checkpoint"]["records"][0]
    assert set(rec) >= {"route_id", "status", "scores", "infractions", "meta"}
    assert set(rec["scores"]) == {"score_composed", "score_route", "score_penalty"}
    assert set(rec["meta"]) == {"route_length", "duration_game", "duration_system"}
    assert out["repetitions"]["scores"]["score_composed"]["std"] == pytest.approx(0.0)


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match=r"route 'bad': points of shape \(1, 2\)"):
        RouteScorer(np.zeros((1, 2)), "bad")
    s = RouteScorer(ROUTE, "r0")
    with pytest.raises(ValueError, match="collision kind 'tree'"):
        s.step(StepReport(time=0.0, position=(0, 0), speed=0, collisions=[(1, "tree")]))
    with pytest.raises(ValueError, match="non-finite"):
        s.step(StepReport(time=0.0, position=(float("nan"), 0), speed=0))
