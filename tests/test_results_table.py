"""The results table: rows from results files, labelled by their model, compared to the expert."""

import json

import pytest

from m2da.config import preset
from sim_client.merge_results import main as merge_main
from sim_client.merge_results import merge
from sim_client.results_table import ResultsError, main, table
from sim_client.scoring import INFRACTIONS, STATUS_AGENT_CRASHED, STATUS_COMPLETED, results


def record(route: str, rc: float, red_lights: int = 0) -> dict:
    infractions = {k: [] for k in INFRACTIONS}
    infractions["red_light"] = ["ran a red light"] * red_lights
    penalty = 0.7 ** red_lights
    return {"index": 0, "route_id": route, "status": STATUS_COMPLETED, "infractions": infractions,
            "scores": {"score_composed": rc * penalty, "score_route": rc, "score_penalty": penalty},
            "meta": {"route_length": 1000.0, "duration_game": 100.0, "duration_system": 10.0}}


def write(path, repetitions, model=None, evaluation=None, digest="abcdef0123456789"):
    out = results(repetitions)
    if model is not None:
        out["service"] = [{"model": model.to_dict(), "checkpoint": {"digest": digest}}]
    if evaluation is not None:
        out["evaluation"] = evaluation
    path.write_text(json.dumps(out))
    return path


def test_rows_are_labelled_by_model_and_compared_to_the_expert(tmp_path, capsys):
    expert = write(tmp_path / "expert.json", [[record("a", 100.0), record("b", 100.0)]])
    lite = preset("lite")
    m2da = write(tmp_path / "m2da.json", [[record("a", 80.0), record("b", 40.0, red_lights=1)],
                                          [record("a", 60.0), record("b", 40.0)]], lite)
    concat = lite.replace(fusion={"views": ("left", "front", "right", "lidar"), "lvafusion": False})
    ablation = write(tmp_path / "concat.json", [[record("a", 20.0), record("b", 20.0)]], concat)
    text = table([expert, m2da, ablation])
    lines = text.splitlines()
    assert len(lines) == 5 and lines[0].startswith("| agent | checkpoint | reps | DS |")
    assert "| expert | - | 1 | 100.0 ± 0.0 |" in lines[2]
    # DS per repetition: (80 + 28) / 2 = 54 and (60 + 40) / 2 = 50 -> 52 +- 2, 52% of the expert's
    assert "| lite: L+F+R+DA+LiDAR, LVAFusion, pre-norm | abcdef01 | 2 | 52.0 ± 2.0 |" in lines[3]
    assert "| 52% |" in lines[3]
    assert "| lite: L+F+R+LiDAR, concat, pre-norm |" in lines[4] and "| 20% |" in lines[4]
    # one red light over 2 repetitions x (0.8 + 0.4 and 0.6 + 0.4 km driven) = 2.2 km
    assert "| 0.45 |" in lines[3]
    assert main([str(expert), str(m2da), "--out", str(tmp_path / "t.md")]) == 0
    assert (tmp_path / "t.md").read_text().count("\n") == 4 and "expert" in capsys.readouterr().out


def test_routes_whose_agent_could_not_go_on_are_named_under_the_table(tmp_path):
    expert = write(tmp_path / "expert.json", [[record("a", 100.0), record("b", 100.0)]])
    lost = {**record("b", 12.5), "status": STATUS_AGENT_CRASHED, "failure": "vehicle 'ego': no control for frame 5"}
    m2da = write(tmp_path / "m2da.json", [[record("a", 80.0), lost]], preset("lite"))
    lines = table([expert, m2da]).splitlines()
    assert len(lines) == 6 and lines[4] == ""
    assert lines[5] == ("lite: L+F+R+DA+LiDAR, LVAFusion, pre-norm (abcdef01): b ended 'Failed - Agent crashed', "
                        "scored on what was driven")
    assert len(table([expert]).splitlines()) == 3  # none: no note


def test_files_that_do_not_compare_are_named(tmp_path, capsys):
    expert = write(tmp_path / "expert.json", [[record("a", 100.0)]])
    other = write(tmp_path / "other.json", [[record("c", 50.0)]], preset("lite"))
    with pytest.raises(ResultsError, match="other.json: routes \\['c'\\] differ"):
        table([expert, other])
    with pytest.raises(ResultsError, match="is an expert run"):
        table([other])
    junk = tmp_path / "junk.json"
    junk.write_text("[1, 2]")
    assert main([str(expert), str(junk)]) == 2
    assert "junk.json: not an m2da-sim results file" in capsys.readouterr().err


def suite_part(path, routes, rcs, model=None, code="c0", **kw):
    """A part of a long10 evaluation: one repetition per list in rcs."""
    reps = [[record(r, rc) for r, rc in zip(routes, rep)] for rep in rcs]
    setup = {"suite": "long10", "routes": routes, "repetitions": len(rcs), "time_limit_s": None, "code": code}
    return write(path, reps, model, setup, **kw)


def test_parts_of_a_suite_merge_in_its_route_order_and_score_again(tmp_path, capsys):
    lite = preset("lite")
    late = suite_part(tmp_path / "late.json", ["long10_3"], [[20.0], [40.0]], lite, code="c1")
    early = suite_part(tmp_path / "early.json", ["long10_1", "long10_0"], [[50.0, 100.0], [70.0, 100.0]], lite)
    out = merge([late, early])
    assert [r["route_id"] for r in out["_checkpoint"]["records"]] == ["long10_0", "long10_1", "long10_3"] * 2
    assert [r["index"] for r in out["_checkpoint"]["records"]] == [0, 1, 2] * 2
    # DS per repetition: (100 + 50 + 20) / 3 and (100 + 70 + 40) / 3
    assert out["repetitions"]["scores"]["score_composed"]["mean"] == pytest.approx((170 + 210) / 6)
    assert out["repetitions"]["scores"]["score_composed"]["std"] == pytest.approx(20 / 3)
    ev = out["evaluation"]
    assert ev["routes"] == ["long10_0", "long10_1", "long10_3"] and ev["checkpoint_digest"] == "abcdef0123456789"
    assert [(p["routes"], p["code"]) for p in ev["parts"]] == [(["long10_3"], "c1"), (["long10_1", "long10_0"], "c0")]
    experts = [suite_part(tmp_path / f"expert{i}.json", routes, [[100.0] * len(routes)] * 2)
               for i, routes in enumerate((["long10_0", "long10_1"], ["long10_3"]))]
    assert merge_main([*map(str, experts), "--out", str(tmp_path / "e.json")]) == 0
    assert merge_main([str(late), str(early), "--out", str(tmp_path / "m.json")]) == 0
    assert "3 routes (long10_0, long10_1, long10_3), 2 repetition(s), DS 63.3 +- 6.7" in capsys.readouterr().out
    assert "| 63% |" in table([tmp_path / "e.json", tmp_path / "m.json"]).splitlines()[3]


def test_repetitions_driven_one_at_a_time_merge_by_the_repetition_each_record_says(tmp_path):
    lite = preset("lite")
    first = suite_part(tmp_path / "r1.json", ["long10_0", "long10_1"], [[100.0, 50.0]], lite)
    third = json.loads(suite_part(tmp_path / "r3.json", ["long10_1", "long10_0"], [[70.0, 90.0]], lite).read_text())
    for r in third["_checkpoint"]["records"]:
        r["repetition"] = 2  # as `evaluate --repetition 3` drives it
    (tmp_path / "r3.json").write_text(json.dumps(third))
    out = merge([tmp_path / "r3.json", first])
    records = out["_checkpoint"]["records"]
    assert [(r["route_id"], r["repetition"], r["index"]) for r in records] == [
        ("long10_0", 0, 0), ("long10_1", 0, 1), ("long10_0", 2, 0), ("long10_1", 2, 1)]
    # DS per repetition: (100 + 50) / 2 and (90 + 70) / 2
    assert out["repetitions"]["scores"]["score_composed"]["mean"] == pytest.approx((75 + 80) / 2)
    ev = out["evaluation"]
    assert ev["repetitions"] == 2 and ev["repetition_numbers"] == [1, 3]
    assert [p["repetitions"] for p in ev["parts"]] == [[3], [1]]
    with pytest.raises(ResultsError, match="route long10_1 of repetition 3 is in both .*r3.json and .*r3b.json"):
        again = tmp_path / "r3b.json"
        again.write_text(json.dumps(third))
        merge([first, tmp_path / "r3.json", again])
    third["_checkpoint"]["records"][0]["repetition"] = 1
    (tmp_path / "mixed.json").write_text(json.dumps(third))
    with pytest.raises(ResultsError, match=r"mixed.json: the records of block 1 say repetitions \[1, 2\]"):
        merge([first, tmp_path / "mixed.json"])


def test_parts_that_do_not_merge_are_named(tmp_path, capsys):
    lite = preset("lite")
    a = suite_part(tmp_path / "a.json", ["long10_0"], [[50.0]], lite)
    with pytest.raises(ResultsError, match="differ in agent: .*a.json: abcdef.*other.json: 9999"):
        merge([a, suite_part(tmp_path / "other.json", ["long10_1"], [[50.0]], lite, digest="9999")])
    with pytest.raises(ResultsError, match="differ in agent: .*a.json: abcdef.*expert.json: expert"):
        merge([a, suite_part(tmp_path / "expert.json", ["long10_1"], [[50.0]])])
    with pytest.raises(ResultsError, match=r"differ in repetitions: repetition 2 has routes \['long10_1'\], "
                                           r"repetition 1 \['long10_0', 'long10_1'\]"):
        merge([a, suite_part(tmp_path / "two.json", ["long10_1"], [[50.0], [60.0]], lite)])
    with pytest.raises(ResultsError, match="route long10_0 of repetition 1 is in both .*a.json and .*again.json"):
        merge([a, suite_part(tmp_path / "again.json", ["long10_0"], [[60.0]], lite)])
    with pytest.raises(ResultsError, match="routes \\['smoke_0'\\] .* are not in suite long10"):
        merge([a, suite_part(tmp_path / "smoke.json", ["smoke_0"], [[60.0]], lite)])
    cut = write(tmp_path / "cut.json", [[record("long10_1", 50.0)]], lite,
                {"suite": "long10", "time_limit_s": 30.0}, digest="abcdef0123456789")
    with pytest.raises(ResultsError, match="differ in time_limit_s: .*a.json: None.*cut.json: 30.0"):
        merge([a, cut])
    assert merge_main([str(a), str(tmp_path / "missing.json"), "--out", str(tmp_path / "m.json")]) == 2
    assert "missing.json: unreadable" in capsys.readouterr().err and not (tmp_path / "m.json").exists()
