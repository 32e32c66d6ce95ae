"""The results table: rows from results files, labelled by their model, compared to the expert."""

import json

import pytest

from m2da.config import preset
from sim_client.results_table import ResultsError, main, table
from sim_client.scoring import INFRACTIONS, STATUS_COMPLETED, results


def record(route: str, rc: float, red_lights: int = 0) -> dict:
    infractions = {k: [] for k in INFRACTIONS}
    infractions["red_light"] = ["ran a red light"] * red_lights
    penalty = 0.7 ** red_lights
    return {"index": 0, "route_id": route, "status": STATUS_COMPLETED, "infractions": infractions,
            "scores": {"score_composed": rc * penalty, "score_route": rc, "score_penalty": penalty},
            "meta": {"route_length": 1000.0, "duration_game": 100.0, "duration_system": 10.0}}


def write(path, repetitions, model=None):
    out = results(repetitions)
    if model is not None:
        out["service"] = [{"model": model.to_dict(), "checkpoint": {"digest": "abcdef0123456789"}}]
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
