"""Training data: the shard format, the collector (resumable, training towns only), the
synthetic attention target."""

import json

import numpy as np
import pytest

from m2da.data import DataError, lidar_of, read_shard, replace_field, summarize, write_shard
from sim_client.attention_target import attention_target
from sim_client.collect import CollectConfig, collect, relabel
from sim_client.run import load_suite, make_episode


def fake_frame(i, rng):
    return {"left": rng.integers(0, 255, (300, 400, 3), dtype=np.uint8),
            "front": rng.integers(0, 255, (300, 400, 3), dtype=np.uint8),
            "right": rng.integers(0, 255, (300, 400, 3), dtype=np.uint8),
            "lidar": rng.normal(0, 10, (100 + i, 4)).astype(np.float32), "stamp": i * 500_000_000,
            "speed": 3.0 + i, "target_point": np.array([10.0, i]), "command": i % 6, "pose": np.array([i, 0, 0.1]),
            "waypoints": rng.normal(0, 5, (10, 2)), "object_map": rng.random((20, 20, 7)),
            "traffic": np.array([1, 0, i % 2]), "attention": rng.integers(0, 255, (150, 200), dtype=np.uint8)}


def test_shard_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    frames = [fake_frame(i, rng) for i in range(3)]
    path = write_shard(tmp_path / "s.npz", frames, {"town": 101, "weather": "fog", "daylight": "noon"})
    shard = read_shard(path)
    assert shard["meta"]["town"] == 101 and shard["meta"]["format"] == 1
    for i, f in enumerate(frames):
        np.testing.assert_array_equal(shard["front"][i], f["front"])
        np.testing.assert_allclose(lidar_of(shard, i), f["lidar"], atol=0.02)  # float16 on disk
        np.testing.assert_allclose(shard["waypoints"][i], f["waypoints"], rtol=1e-6)
        assert shard["command"][i] == f["command"] and shard["stamp"][i] == f["stamp"]
    assert summarize([path])["frames"] == 3
    assert not list(tmp_path.glob("*.tmp*"))


def test_bad_shards_are_named(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        read_shard(tmp_path / "none.npz")
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(DataError, match="not a readable"):
        read_shard(tmp_path / "junk.npz")
    np.savez(tmp_path / "partial.npz", stamp=np.zeros(2))
    with pytest.raises(DataError, match="missing"):
        read_shard(tmp_path / "partial.npz")
    with pytest.raises(DataError, match="front of shape"):
        frame = fake_frame(0, np.random.default_rng(1))
        frame["front"] = frame["front"][:10]
        write_shard(tmp_path / "bad.npz", [frame], {})


def test_collect_refuses_evaluation_towns(tmp_path):
    with pytest.raises(ValueError, match="evaluation towns"):
        CollectConfig(tmp_path, towns=(101, 505))


def test_collect_labels_frames_and_resumes(tmp_path):
    cfg = CollectConfig(tmp_path, towns=(101, 102), frames=8, max_episode_s=14.0, perturb_every_s=(6.0, 7.0))
    first = collect(cfg, progress=False)
    assert first["frames"] >= 8
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    shards = [e["shard"] for e in manifest["episodes"] if e["shard"]]
    shard = read_shard(tmp_path / shards[0])
    n = len(shard["stamp"])
    assert np.all(np.diff(shard["stamp"]) >= 500_000_000)  # 2 Hz, frames during pushes left out
    assert shard["object_map"].shape == (n, 20, 20, 7) and shard["attention"].max() == 255
    assert np.all(np.isfinite(shard["waypoints"])) and shard["meta"]["town"] in (101, 102)
    more = collect(CollectConfig(tmp_path, towns=(101, 102), frames=first["frames"] + 5, max_episode_s=14.0,
                                 perturb_every_s=(6.0, 7.0)), progress=False)
    assert more["frames"] >= first["frames"] + 5
    again = json.loads((tmp_path / "manifest.json").read_text())
    assert again["episodes"][:len(manifest["episodes"])] == manifest["episodes"]  # kept, not redone
    with pytest.raises(ValueError, match="other settings.*'seed': \\(0, 3\\)"):
        collect(CollectConfig(tmp_path, towns=(101, 102), frames=100, seed=3, max_episode_s=14.0,
                              perturb_every_s=(6.0, 7.0)), progress=False)


def test_relabel_replays_the_drives_and_refuses_a_changed_simulator(tmp_path):
    collect(CollectConfig(tmp_path, towns=(101,), frames=4, max_episode_s=14.0, perturb_every_s=(6.0, 7.0)),
            progress=False)
    path = tmp_path / json.loads((tmp_path / "manifest.json").read_text())["episodes"][0]["shard"]
    shard = read_shard(path)
    replace_field(path, "traffic", 1 - shard["traffic"])
    assert relabel(tmp_path, progress=False)["frames"] == len(shard["stamp"])
    again = read_shard(path)
    assert np.array_equal(again["traffic"], shard["traffic"]) and np.array_equal(again["front"], shard["front"])
    with pytest.raises(DataError, match="collected with seed 0, not 5"):
        relabel(tmp_path, seed=5, progress=False)
    replace_field(path, "pose", shard["pose"] + 1.0)
    with pytest.raises(DataError, match="simulator has changed"):
        relabel(tmp_path, progress=False)
    with pytest.raises(DataError, match="speed has shape"):
        replace_field(path, "speed", np.zeros(3))


def test_collect_stops_when_no_episode_can_give_frames(tmp_path):
    cfg = CollectConfig(tmp_path, towns=(101,), frames=5, max_episode_s=3.0)
    with pytest.raises(RuntimeError, match="gave no frames"):
        collect(cfg, progress=False)


def test_attention_target_peaks_on_the_route_ahead():
    world = make_episode(load_suite("smoke")[0]).world
    target = attention_target(world, 0)
    assert target.shape == (150, 200) and target.max() == pytest.approx(1.0)
    row, col = np.unravel_index(np.argmax(target), target.shape)
    assert 40 < col < 160 and 60 < row < 120  # ahead, on the road below the horizon
