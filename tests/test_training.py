"""m2da-train on tiny data it collects itself: both commands for two steps, resume, the
frozen DA predictor, and DDP with two CPU processes (gloo)."""

import dataclasses
import json
import math
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from zenoh_helpers import free_port

from m2da import checkpoint
from m2da.calibrate import by_look
from m2da.calibrate import main as calibrate_main
from m2da.config import LIDAR_TRACKING, ConfigError, ControllerConfig, ObjectMapConfig, override, preset
from m2da.model import build
from m2da.objects import encode
from m2da.ship import (
    best_f1,
    calibrate_confirm,
    command_of,
    detection_match,
    detection_scores,
    imported_from,
    light_stands,
    runs,
    settings_of,
    ship,
    widen,
)
from m2da.training import TrainConfig, frozen_parts, import_compatible, main, split_shards
from sim_client.collect import CollectConfig, collect


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = tmp_path_factory.mktemp("train_data")
    collect(CollectConfig(out, towns=(101, 102), frames=14, max_episode_s=14.0, perturb_every_s=(6.0, 7.0)),
            progress=False)
    return out


def run(*args) -> int:
    return main([*map(str, args), "--preset", "tiny", "--batch-size", "2", "--max-steps", "2", "--threads", "2"])


def test_validation_towns_are_held_out(data):
    train, val, towns = split_shards((data,), ())
    assert towns == (102,) and train and val and not set(train) & set(val)
    with pytest.raises(ValueError, match="both sides"):
        split_shards((data,), (101, 102))


def town_folder(data, town: int, out):
    """A collect folder at `out` with the episodes of `data` from `town` alone, as a collect
    run in that town would make it."""
    manifest = json.loads((data / "manifest.json").read_text())
    out.mkdir()
    episodes = [e for e in manifest["episodes"] if e["town"] == town]
    for e in episodes:
        if e["shard"]:
            shutil.copy(data / e["shard"], out / e["shard"])
    (out / "manifest.json").write_text(json.dumps({**manifest, "episodes": episodes}))
    return out


def test_several_collect_folders_make_one_dataset(data, tmp_path):
    folders = [town_folder(data, town, tmp_path / str(town)) for town in (101, 102)]
    train, val, towns = split_shards(tuple(folders), ())
    assert towns == (102,)
    assert {p.parent for p in train} == {folders[0]} and {p.parent for p in val} == {folders[1]}
    with pytest.raises(ValueError, match="no manifest"):
        split_shards((folders[0], tmp_path), ())


def test_attention_trains_resumes_and_draws_its_curves(data, tmp_path):
    out = tmp_path / "da"
    assert run("attention", "--data", data, "--out", out, "--epochs", "1") == 0
    first = json.loads((out / "history.json").read_text())
    assert len(first) == 1 and {"val_KLD", "val_CC", "val_SIM", "val_NSS"} <= set(first[0])
    assert (out / "curves.png").stat().st_size > 1000
    assert checkpoint.read_metadata(out / "last.safetensors")["trained"] == "true"
    assert run("attention", "--data", data, "--out", out, "--epochs", "2", "--resume") == 0
    history = json.loads((out / "history.json").read_text())
    assert [r["epoch"] for r in history] == [1, 2] and history[0] == first[0]


def test_attention_learns_from_a_public_dataset_as_its_own_domain(data, tmp_path):
    import cv2
    import numpy as np

    clip = tmp_path / "dada" / "1" / "001"
    (clip / "images").mkdir(parents=True)
    (clip / "maps").mkdir()
    for i in range(6):
        cv2.imwrite(str(clip / "images" / f"{i}.png"), np.full((120, 160, 3), 30 * i, np.uint8))
        m = np.zeros((120, 160), np.uint8)
        cv2.circle(m, (40 + 10 * i, 60), 12, 255, -1)
        cv2.imwrite(str(clip / "maps" / f"{i}.png"), m)
    out = tmp_path / "da"
    assert run("attention", "--data", data, "--out", out, "--epochs", "1", "--gaze", f"dada={tmp_path / 'dada'}") == 0
    row = json.loads((out / "history.json").read_text())[0]
    assert {"val_dada_KLD", "val_dada_CC", "val_dada_SIM", "val_dada_NSS"} <= set(row)


def test_drive_trains_with_the_da_predictor_frozen(data, tmp_path, capsys):
    da = tmp_path / "da"
    assert run("attention", "--data", data, "--out", da, "--epochs", "1") == 0
    assert run("drive", "--data", data, "--out", tmp_path / "drive", "--epochs", "1", "--da",
               da / "last.safetensors") == 0
    before, _ = checkpoint.load(da / "last.safetensors")
    after, _ = checkpoint.load(tmp_path / "drive" / "last.safetensors")
    a, b = before.state_dict(), after.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a if k.startswith("attention."))
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("decoder."))
    assert json.loads((tmp_path / "drive" / "history.json").read_text())[0]["val_waypoints"] > 0
    # a second stage goes on from the first one's weights
    assert run("drive", "--data", data, "--out", tmp_path / "drive2", "--epochs", "1", "--da",
               da / "last.safetensors", "--init", tmp_path / "drive" / "last.safetensors",
               "--set", "controller.stop_distance=3.0") == 0
    after, _ = checkpoint.load(tmp_path / "drive2" / "last.safetensors")
    assert checkpoint.read_metadata(tmp_path / "drive2" / "last.safetensors")["init_digest"] == checkpoint.digest(
        tmp_path / "drive" / "last.safetensors")
    # shipping it: int8 weights, trained, with a model card that states data, commands and accuracy
    shipped, card = ship(tmp_path / "drive2", tmp_path / "ship" / "m2da_tiny.safetensors", da)
    meta = checkpoint.read_metadata(shipped)
    assert meta["trained"] == "true" and meta["m2da_weights"] == "int8" and "da_validation" in meta
    assert json.loads(meta["input_sensitivity"])["frames"] > 1
    assert shipped.stat().st_size < 0.3 * (tmp_path / "drive2" / "last.safetensors").stat().st_size
    text = card.read_text()
    assert "m2da-train attention --data" in text and "m2da-train drive --data" in text and "--da " in text
    assert "## Does it look at its inputs?" in text and "| decoder_perception_relative_spread |" in text
    assert "driving model, stage 1 of 2" in text and f"--init {tmp_path / 'drive' / 'last.safetensors'}" in text
    assert "| int8 weights, bf16 (the service, where bf16 is native) |" in text and "not human gaze" in text
    assert re.search(r"label frequency gives a BCE of 0\.\d{3} \(red light\), 0\.\d{3} \(stop sign\)", text)
    calibration = json.loads(meta["stop_calibration"])
    shipped_cfg = checkpoint.load(shipped)[1]
    assert shipped_cfg.controller.red_light_threshold == calibration["red_light"]["chosen"]["threshold"]
    # the controller is not trained: what ships is today's, with the thresholds chosen here
    assert after.cfg.controller.stop_distance == 3.0 and shipped_cfg.controller == dataclasses.replace(
        ControllerConfig(), red_light_threshold=shipped_cfg.controller.red_light_threshold,
        stop_sign_threshold=shipped_cfg.controller.stop_sign_threshold,
        stop_sign_confirm=json.loads(meta["stop_sign_confirm"])["chosen"]["confirm"])
    assert "### The stop sign's confirm level" in text
    assert "## Stop thresholds" in text and "| red light" in text
    stands = json.loads(meta["red_light_by_stand"])
    assert sum(c["frames"] for c in stands.values()) <= calibration["red_light"]["frames"]
    assert "### The red light output by how the car stood" in text and "| standing at green after a red |" in text
    # the DA predictor against the attention target, in figures and in a picture
    assert "## Driver attention" in text and "frozen in every stage above" in text
    assert re.search(r"\| mean \| \d+\.\d{3} \| -?0\.\d{3} \| 0\.\d{3} \| -?\d+\.\d{3} \|", text)
    assert (shipped.parent / "m2da_tiny_attention.png").stat().st_size > 1000 and "m2da_tiny_attention.png" in text
    objects = json.loads(meta["object_map"])
    assert objects["chosen"]["frames"] > 0 and "## Object map" in text
    assert shipped_cfg.objects.threshold == objects["chosen"]["threshold"]
    # an object map that learnt nothing leaves the tracker the LiDAR's clusters
    assert shipped_cfg.tracker == (dataclasses.replace(after.cfg.tracker, **LIDAR_TRACKING) if not objects["learnt"]
                                   else after.cfg.tracker)
    assert ("tracks the LiDAR's clusters instead" in text) == (not objects["learnt"])
    assert shipped_cfg.replace(controller=after.cfg.controller, objects=after.cfg.objects,
                               tracker=after.cfg.tracker) == after.cfg  # all else
    # its levels chosen again on frames of its held-out town (102), not of a town it trained on
    assert calibrate_main([str(shipped), "--data", str(town_folder(data, 101, tmp_path / "101"))]) == 2
    broken = town_folder(data, 102, tmp_path / "broken")
    next(broken.glob("*.npz")).write_bytes(b"PK not a shard")
    assert calibrate_main([str(shipped), "--data", str(broken)]) == 2
    assert "not a readable shard" in capsys.readouterr().err
    assert calibrate_main([str(shipped), "--data", str(town_folder(data, 102, tmp_path / "102")), "--json",
                           str(tmp_path / "levels.json"), "--png", str(tmp_path / "peaks.png")]) == 0
    assert (tmp_path / "peaks.png").stat().st_size > 1000
    again = json.loads((tmp_path / "levels.json").read_text())
    assert sum(look["frames"] for look in again["by_look"]["weather"].values()) == again["frames"]
    assert "weather:" in capsys.readouterr().out
    assert again["frames"] == calibration["red_light"]["frames"] and again["digest"] == checkpoint.digest(shipped)[:12]
    assert {k: v["stored"] for k, v in again["levels"].items()} == {
        "controller.red_light_threshold": shipped_cfg.controller.red_light_threshold,
        "controller.stop_sign_threshold": shipped_cfg.controller.stop_sign_threshold,
        "controller.stop_sign_confirm": shipped_cfg.controller.stop_sign_confirm,
        "objects.threshold": shipped_cfg.objects.threshold}


def test_the_card_names_the_checkpoint_its_first_stage_imported(tmp_path):
    out = tmp_path / "m2da_lite.safetensors"
    first = {"config": {"init": "runs/shipped/old.safetensors"}, "meta": {"init_digest": "ab" * 32}}
    assert imported_from(first, out) == [
        "The first stage imported its weights from `runs/shipped/old.safetensors` (digest abababababab).", ""]
    (tmp_path / "m2da_lite_abababab.md").write_text("# the earlier card")
    assert imported_from(first, out)[0].endswith("how those were trained is in its card, `m2da_lite_abababab.md`.")
    assert imported_from({"config": {"init": None}, "meta": {}}, out) == []


def test_the_card_gives_the_settings_that_rebuild_a_stage_from_todays_preset():
    off = ("heads.traffic_signals=0", "heads.waypoint_signals=false", "heads.signal_only=[]")
    older = override(preset("lite"), "heads.object_bev=0", *off, "camera.signal_size=[96, 256]")
    settings = settings_of(older, {"preset": "lite"})
    assert settings == ["camera.signal_size=[96,256]", "heads.object_bev=0", *off]
    assert override(preset("lite"), *settings) == older
    assert settings_of(preset("lite"), {"preset": "lite"}) == []
    assert settings_of(older.replace(controller={"stop_distance": 3.0}), {"preset": "lite"}) == settings
    stage = {"kind": "drive", "data": ["d"], "out": "o", "preset": "lite", "epochs": 1, "batch_size": 8,
             "settings": ["heads.object_bev=0"]}
    assert command_of(stage).endswith("--set heads.object_bev=0")  # as given, without the stored config
    assert command_of(stage, older).endswith("--set " + " ".join(settings))


def test_detection_scores_at_a_threshold():
    prob, label = np.array([0.9, 0.8, 0.6, 0.2, 0.1]), np.array([True, False, True, True, False])
    assert detection_scores(prob, label, 0.7) == pytest.approx(
        {"threshold": 0.7, "precision": 0.5, "recall": 1 / 3, "f1": 0.4})
    assert detection_scores(prob, label, 0.95)["f1"] == 0.0  # nothing detected: no division by zero


def test_object_map_detections_are_matched_to_the_labelled_agents():
    cfg = ObjectMapConfig()
    agents = np.array([[10.2, 0.3, 0, 4.5, 2, 3], [5.0, -6.0, 0, 4.5, 2, 0]])
    label = encode(agents, cfg)
    pred = np.zeros_like(label)
    found = encode(agents[:1] + [1.2, 0.5, 0, 0, 0, 0], cfg)  # 1.3 m from the first agent
    pred[..., 0] = 0.95 * found[..., 0]
    pred[..., 1:] = found[..., 1:]
    pred[2, 3, 0] = 0.97  # a detection where there is no agent
    pred[7, 12, 0] = 0.5  # below the threshold
    s = detection_match(pred[None], label[None], cfg)
    assert (s["agents"], s["detections"]) == (2, 2)
    assert (s["precision"], s["recall"]) == (0.5, 0.5)
    assert s["occupied_prob"] == pytest.approx(0.0) and s["empty_prob"] > 0
    none = detection_match(np.zeros_like(label)[None], np.zeros_like(label)[None], cfg)
    assert (none["precision"], none["recall"], none["detections"]) == (0.0, 0.0, 0)


def test_bad_arguments_are_named(data, tmp_path, capsys):
    assert main(["drive", "--data", str(tmp_path), "--out", str(tmp_path / "x")]) == 2
    assert "manifest.json" in capsys.readouterr().err
    with pytest.raises(ValueError, match="kind='fly'"):
        TrainConfig("fly", data, tmp_path)
    with pytest.raises(ValueError, match="gaze datasets"):
        TrainConfig("attention", data, tmp_path, gaze=(("eyes", tmp_path),))


def test_ddp_with_two_cpu_processes(data, tmp_path):
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
               str(free_port()), "-m", "m2da.training", "drive", "--data", str(data), "--out", str(out),
               "--preset", "tiny", "--batch-size", "2", "--max-steps", "2", "--epochs", "1", "--threads", "1"]
    run_ = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)
    assert run_.returncode == 0, run_.stderr[-3000:]
    assert "2 process(es)" in run_.stdout
    assert (out / "last.safetensors").exists()


def test_drive_trains_under_bf16_autocast(data, tmp_path):
    out = tmp_path / "bf16"
    assert run("drive", "--data", data, "--out", out, "--epochs", "1", "--precision", "bf16") == 0
    meta = checkpoint.read_metadata(out / "last.safetensors")
    assert json.loads(meta["train_config"])["precision"] == "bf16" and float(meta["wall_s"]) > 0
    history = json.loads((out / "history.json").read_text())
    assert all(map(math.isfinite, (history[0]["train_total"], history[0]["val_total"])))


def test_an_ablation_variant_trains_and_its_checkpoint_says_which(data, tmp_path, capsys):
    out = tmp_path / "neither"
    assert run("drive", "--data", data, "--out", out, "--epochs", "1", "--variant", "neither") == 0
    cfg = checkpoint.read_config(out / "last.safetensors")
    assert cfg.fusion.views == ("left", "front", "right", "lidar") and not cfg.fusion.lvafusion
    assert run("drive", "--data", data, "--out", tmp_path / "x", "--variant", "front", "--da",
               out / "last.safetensors") == 2
    assert "has no DA predictor to load (drop --da)" in capsys.readouterr().err


def test_frozen_parts_keep_their_batch_norm_statistics(data, tmp_path):
    assert run("drive", "--data", data, "--out", tmp_path / "a", "--epochs", "1") == 0
    assert run("drive", "--data", data, "--out", tmp_path / "b", "--epochs", "1", "--init",
               tmp_path / "a" / "last.safetensors", "--freeze", "camera_encoder.", "lidar_encoder.") == 0
    before, _ = checkpoint.load(tmp_path / "a" / "last.safetensors")
    after, _ = checkpoint.load(tmp_path / "b" / "last.safetensors")
    a, b = before.state_dict(), after.state_dict()
    stats = [k for k in a if k.startswith(("camera_encoder.", "lidar_encoder.")) and "running_" in k]
    assert stats and all(torch.equal(a[k], b[k]) for k in stats)  # in train mode they would follow the batches
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("decoder."))


def test_frozen_parts_are_the_largest_fully_fixed_modules():
    model = torch.nn.Sequential(torch.nn.Sequential(torch.nn.Linear(2, 2), torch.nn.BatchNorm1d(2)),
                                torch.nn.Sequential(torch.nn.Linear(2, 2), torch.nn.BatchNorm1d(2)))
    for p in [*model[0].parameters(), *model[1][1].parameters()]:
        p.requires_grad_(False)
    assert frozen_parts(model) == [model[0], model[1][1]]


def test_stages_add_the_signal_branch_then_let_the_waypoint_head_read_it(data, tmp_path):
    assert run("drive", "--data", data, "--out", tmp_path / "a", "--epochs", "1",
               "--set", "heads.traffic_signals=0", "heads.waypoint_signals=false", "heads.signal_only=[]",
               "heads.object_bev=0") == 0
    assert checkpoint.read_config(tmp_path / "a" / "last.safetensors").heads.traffic_signals == 0
    frozen = ("attention.", "camera_encoder.", "lidar_encoder.", "tokenizer.", "fusion.", "encoder.", "decoder.",
              "waypoint_head.", "object_head.")
    assert run("drive", "--data", data, "--out", tmp_path / "b", "--epochs", "1",
               "--set", "heads.object_bev=0", "heads.waypoint_signals=false", "heads.signal_only=[]",
               "--init", tmp_path / "a" / "last.safetensors", "--mix-shards", "0", "--freeze", *frozen) == 0
    before, _ = checkpoint.load(tmp_path / "a" / "last.safetensors")
    after, cfg = checkpoint.load(tmp_path / "b" / "last.safetensors")
    assert cfg.heads.traffic_signals > 0 and cfg.heads.object_bev == 0
    a, b = before.state_dict(), after.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a if k.startswith(frozen))
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("traffic_head."))
    assert any(k.startswith("signals.") for k in b) and not any(k.startswith("signals.") for k in a)
    assert json.loads(checkpoint.read_metadata(tmp_path / "b" / "last.safetensors")["train_config"])["mix_shards"] == 0

    rest = ("attention.", "camera_encoder.", "lidar_encoder.", "tokenizer.", "fusion.", "encoder.", "decoder.",
            "object_head.", "signals.", "traffic_head.")
    assert run("drive", "--data", data, "--out", tmp_path / "c", "--epochs", "1", "--set", "heads.object_bev=0",
               "--init", tmp_path / "b" / "last.safetensors", "--mix-shards", "0", "--freeze", *rest) == 0
    last, cfg = checkpoint.load(tmp_path / "c" / "last.safetensors")
    c = last.state_dict()
    assert cfg.heads.waypoint_signals and "waypoint_head.embed_signals.weight" not in b
    assert c["waypoint_head.embed_signals.weight"].abs().sum() > 0  # started at zero
    assert all(torch.equal(b[k], c[k]) for k in b if k.startswith(rest))
    assert run("drive", "--data", data, "--out", tmp_path / "d", "--set", "heads.bogus=1") == 2


def test_a_traffic_head_of_its_own_signal_branch_learns_and_leaves_the_plan_as_it_was(data, tmp_path):
    assert run("drive", "--data", data, "--out", tmp_path / "a", "--epochs", "1") == 0
    shared = tmp_path / "a" / "last.safetensors"
    before, cfg = checkpoint.load(shared)
    own = build(override(cfg, "heads.traffic_own_signals=true"))
    taken = import_compatible(own, shared)
    a = before.state_dict()
    copied = {"traffic_" + k for k in a if k.startswith("signals.")}
    assert {k for k in taken if k.startswith("traffic_signals.")} == copied
    assert all(torch.equal(own.state_dict()["traffic_" + k], a[k]) for k in a if k.startswith("signals."))

    learn = ("traffic_signals.", "traffic_head.")
    frozen = tuple(f"{name}." for name, _ in before.named_children() if not f"{name}.".startswith(learn))
    assert run("drive", "--data", data, "--out", tmp_path / "b", "--epochs", "1",
               "--set", "heads.traffic_own_signals=true", "--init", shared, "--mix-shards", "0",
               "--freeze", *frozen) == 0
    after, cfg = checkpoint.load(tmp_path / "b" / "last.safetensors")
    b = after.state_dict()
    assert cfg.heads.traffic_own_signals and all(torch.equal(a[k], b[k]) for k in a if not k.startswith(learn))
    assert any(not torch.equal(b["traffic_" + k], a[k]) for k in a if k.startswith("signals."))
    torch.manual_seed(0)
    inputs = {v: torch.rand(1, *before.input_shape(v)) for v in before.input_names()}
    inputs["target_point"] = torch.tensor([[12.0, -1.0]])
    with torch.no_grad():
        old, new = before.eval()(inputs), after.eval()(inputs)
    assert torch.equal(old["waypoints"], new["waypoints"]) and not torch.equal(old["traffic"], new["traffic"])
    with pytest.raises(ConfigError, match="heads.traffic_own_signals=True: expected False unless the waypoint GRU"):
        override(cfg, "heads.waypoint_signals=false")


def test_a_stand_that_began_at_red_is_standing_at_green_once_the_light_turns():
    speed = np.array([3.0, 1.0, 0.0, 0.0, 0.0, 2.0, 0.05, 0.0, 4.0])
    red = np.array([0, 1, 1, 1, 0, 0, 0, 0, 0], bool)
    assert light_stands(speed, red).tolist() == [
        "", "moving at red", "standing at red", "standing at red", "standing at green after a red", "",
        "standing otherwise", "standing otherwise", ""]


def test_the_stop_sign_confirm_level_is_the_highest_that_the_sign_approaches_reach():
    episode = np.array([0] * 16 + [1] * 5 + [2] * 6)
    label = np.zeros(27, bool)
    label[[2, 3, 4, 12, 13, 17, 18, 23, 24]] = True
    prob = np.full(27, 0.1)
    prob[[1, 2, 3, 4, 8, 12, 13]] = [0.98, 0.6, 0.9, 0.5, 0.8, 0.2, 0.2]  # fired a frame before the label; frame 8
    prob[[23, 24, 25]] = [0.4, 0.87, 0.3]  # is a glimpse, 4 frames after the approach and 4 before a stand
    speed = np.full(27, 4.0)
    speed[10:16] = 0.0  # the car stands from frame 10: at 12 the sign's label comes on
    assert runs(label, episode).tolist() == [-1, -1, 0, 0, 0] + [-1] * 7 + [1, 1, -1, -1, -1, 2, 2] + [-1] * 4 + \
        [3, 3, -1, -1]
    assert widen(label, episode, 2)[[0, 6, 7, 9, 10, 15, 16, 19, 20, 21]].tolist() == [
        True, True, False, False, True, True, True, True, True, True]  # never into the next episode's frames
    c = calibrate_confirm(prob, label, episode, speed, threshold=0.3, default=0.75)
    assert c["learnt"] and (c["approaches"], c["missed"], c["standing"], c["firings"]) == (2, 1, 1, 1)
    assert c["approach_peaks"] == [0.98, 0.87] and c["firing_peaks"] == [0.8]
    assert c["chosen"] == {"confirm": 0.85, "approaches_reaching": 1.0, "firings_reaching": 0.0}
    assert c["config"] == {"confirm": 0.75, "approaches_reaching": 1.0, "firings_reaching": 1.0}
    # a head that reads under its threshold at a sign, or no sign at all: the default stays
    for p, signs in ((prob * 0.2, label), (prob, np.zeros_like(label))):
        weak = calibrate_confirm(p, signs, episode, speed, threshold=0.3, default=0.75)
        assert not weak["learnt"] and weak["chosen"]["confirm"] == 0.75


def test_the_stored_levels_are_figured_on_the_frames_of_each_weather_and_daylight():
    """Three episodes: a clear noon with a red light the head reads and a sign approach peaking
    at 0.6, a foggy noon with a glimpse, and a clear night where the red light output never fires."""
    cfg = preset("tiny")  # red light 0.5, stop sign 0.5, confirm 0.75
    episode = np.repeat([0, 1, 2], 6)
    traffic, label = np.full((18, 3), 0.1), np.zeros((18, 3), bool)
    label[[1, 2], 0], traffic[[1, 2, 3], 0] = True, [0.9, 0.8, 0.7]  # one false red light frame
    label[[4, 5], 1], traffic[[4, 5], 1] = True, [0.55, 0.6]  # the clear noon's sign
    traffic[9, 1] = 0.8  # the fog's glimpse
    label[[13, 14], 0] = True  # the night's red light, never read
    looks = [{"weather": "clear", "daylight": "noon"}, {"weather": "fog", "daylight": "noon"},
             {"weather": "clear", "daylight": "night"}]
    outputs = {"traffic": traffic, "traffic_label": label, "episode": episode, "speed": np.full(18, 3.0)}
    split = by_look(outputs, looks, cfg)
    assert list(split) == ["weather", "daylight"] and list(split["weather"]) == ["clear", "fog"]
    clear, fog, night = split["weather"]["clear"], split["weather"]["fog"], split["daylight"]["night"]
    assert (clear["episodes"], clear["frames"], clear["red_light_positives"]) == (2, 12, 4)
    assert clear["red_light_precision"] == pytest.approx(2 / 3) and clear["red_light_recall"] == 0.5
    assert (clear["sign_approaches"], clear["lowest_approach"], clear["approaches_reaching"]) == (1, 0.6, 0.0)
    assert (fog["sign_approaches"], fog["lowest_approach"], fog["glimpses"], fog["glimpses_reaching"]) == (
        0, None, 1, 1.0)
    assert fog["red_light_precision"] is None and fog["red_light_recall"] is None  # no firing, no positive
    assert night["red_light_precision"] is None and night["red_light_recall"] == 0.0
    assert split["daylight"]["noon"]["frames"] == 12


def test_a_threshold_is_calibrated_only_where_it_is_right_more_often_than_wrong():
    noisy = {"threshold": 0.65, "precision": 0.01, "f1": 0.02}
    good = {"threshold": 0.8, "precision": 0.7, "f1": 0.4}
    better_but_noisy = {"threshold": 0.3, "precision": 0.45, "f1": 0.5}
    assert best_f1([noisy, better_but_noisy, good]) is good
    assert best_f1([noisy, better_but_noisy]) is None
    assert best_f1([{"threshold": 0.9, "precision": 0.0, "f1": 0.0}]) is None
