import copy
import dataclasses

import numpy as np
import pytest
import torch

from m2da.pipeline import DrivePipeline, Frame
from m2da.preprocess import SensorError

NS = 50_000_000


def _frame(stamp, seed=0):
    rng = np.random.default_rng(seed)
    image = lambda: rng.integers(0, 255, (600, 800, 3), dtype=np.uint8)  # noqa: E731
    points = np.column_stack([rng.uniform(-5, 30, (3000, 2)), rng.uniform(0, 2, (3000, 2))]).astype(np.float32)
    return Frame(stamp, image(), image(), image(), points, 3.0, np.array([12.0, 1.0], np.float32),
                 (stamp * 1e-9 * 3.0, 0.0, 0.0))


@pytest.fixture
def pipeline(tiny_model):
    return DrivePipeline(tiny_model)


def test_results_for_each_vehicle(pipeline):
    results = pipeline.step({"a": _frame(0, 1), "b": _frame(0, 2)})
    assert set(results) == {"a", "b"}
    r = results["a"]
    assert r.waypoints.shape == (10, 2) and r.stamp == 0
    assert set(r.traffic) == {"red_light", "stop_sign", "junction"}
    assert r.attention.shape == (64, 64) and r.attention.max() == pytest.approx(1.0)
    assert -1 <= r.control.steer <= 1 and 0 <= r.control.throttle <= 1 and r.control.brake in (0.0, 1.0)
    assert r.timings["batch"] == 2 and r.timings["forward_ms"] > 0


def test_batching_does_not_change_a_vehicles_answer(tiny_model):
    alone, together = DrivePipeline(tiny_model), None
    a1 = alone.step({"a": _frame(0, 1)})["a"]
    a2 = alone.step({"a": _frame(NS, 3)})["a"]
    together = DrivePipeline(tiny_model)
    together.step({"a": _frame(0, 1)})
    b = together.step({"b": _frame(0, 2), "a": _frame(NS, 3)})  # b is new, a on its second frame
    assert np.allclose(b["a"].waypoints, a2.waypoints, atol=1e-4)
    assert not np.allclose(a1.waypoints, a2.waypoints)


def test_da_state_carries_and_resets_when_time_goes_back(pipeline):
    pipeline.step({"a": _frame(0)})
    first = pipeline.vehicles["a"].da_hidden.clone()
    pipeline.step({"a": _frame(NS)})
    assert not torch.equal(pipeline.vehicles["a"].da_hidden, first)
    pipeline.step({"a": _frame(0)})  # replay restarted: state starts over
    assert torch.equal(pipeline.vehicles["a"].da_hidden, first)


def test_a_vehicle_starts_afresh_only_when_its_stamps_skip_more_than_forget_after_s(tiny_model):
    pipeline = DrivePipeline(tiny_model, forget_after_s=2.0)
    pipeline.step({"a": _frame(0)})
    kept = pipeline.vehicles["a"]
    pipeline.step({"a": _frame(40 * NS)})  # 2 s on: a slow answer or a paused simulator, not an absence
    assert pipeline.vehicles["a"] is kept
    pipeline.step({"a": _frame(81 * NS)})  # 2.05 s on: it went away and came back
    assert pipeline.vehicles["a"] is not kept
    with pytest.raises(ValueError, match="forget_after_s=0"):
        DrivePipeline(tiny_model, forget_after_s=0)


def test_bad_frames_are_named(pipeline):
    frame = _frame(0)
    frame.lidar = None
    with pytest.raises(SensorError, match="vehicle 'a': lidar of shape None"):
        pipeline.step({"a": frame})
    frame = _frame(0)
    frame.front = None
    with pytest.raises(SensorError, match="camera 'front' is missing"):
        pipeline.step({"a": frame})
    frame = _frame(0)
    frame.left = frame.left[..., 0]
    with pytest.raises(SensorError, match=r"vehicle 'a': camera 'left': image of shape \(600, 800\)"):
        pipeline.step({"a": frame})
    frame = _frame(0)
    frame.target_point = np.array([np.nan, 0.0])
    with pytest.raises(SensorError, match="target_point"):
        pipeline.step({"a": frame})
    assert "a" not in pipeline.vehicles  # nothing half-updated


def test_a_variant_reads_only_its_own_sensors(tiny_cfg):
    from m2da.ablations import variant
    from m2da.model import build

    pipe = DrivePipeline(build(variant(tiny_cfg, "front")))
    assert pipe.sensors == ("front",)
    frame = _frame(0)
    frame.left = frame.right = frame.lidar = None  # absent, and not needed
    assert pipe.step({"a": frame})["a"].waypoints.shape == (10, 2)
    frame.front = None
    with pytest.raises(SensorError, match="camera 'front' is missing"):
        pipe.step({"a": frame})


def test_from_checkpoint_in_bf16(tiny_model, tmp_path):
    from m2da.checkpoint import save
    path = save(tmp_path / "tiny.safetensors", tiny_model)
    pipe = DrivePipeline.from_checkpoint(str(path), precision="bf16")
    assert pipe.step({"a": _frame(0)})["a"].waypoints.dtype == np.float64


def test_auto_precision_is_bf16_only_where_it_runs_natively():
    from m2da.model import native_bf16, resolve_precision

    assert resolve_precision("fp32") == "fp32" and resolve_precision("bf16") == "bf16"
    assert resolve_precision("auto") == ("bf16" if native_bf16() else "fp32")
    assert resolve_precision("auto", "cuda") == "bf16"


def test_the_front_camera_gives_the_model_its_crop_and_its_signal_band(tiny_model):
    pipeline = DrivePipeline(copy.deepcopy(tiny_model))
    assert pipeline.sensors == ("left", "front", "right", "lidar")
    frame = _frame(0)
    inputs = pipeline.sensor_inputs("front", frame.front)
    assert set(inputs) == {"front", "front_signals"}
    assert inputs["front_signals"].shape == (*pipeline.cfg.camera.signal_size, 3)
    parts = {name: pipeline.sensor_inputs(name, getattr(frame, name)) for name in pipeline.sensors}
    ready = pipeline.step({"a": Frame(0, None, None, None, None, 3.0, frame.target_point, frame.pose)}, {"a": parts})
    fresh = DrivePipeline(tiny_model).step({"a": frame})
    assert np.allclose(ready["a"].waypoints, fresh["a"].waypoints)
    assert ready["a"].traffic == pytest.approx(fresh["a"].traffic)


def test_the_lidar_stops_the_car_before_an_obstacle_the_object_map_does_not_see(tiny_model):
    frame = _frame(0, 1)
    angle = np.linspace(-np.pi, np.pi, 400)  # a ring of posts 3.5 m around the car: any plan meets it
    ring = np.array([[3.5 * np.cos(a), 3.5 * np.sin(a), z, 0.5] for a in angle for z in (0.5, 1.0, 1.5)])
    ground = np.column_stack([np.random.default_rng(0).uniform(0, 25, (2000, 2)), np.zeros((2000, 2))])
    frame.lidar = np.vstack([ring, ground]).astype(np.float32)
    control = DrivePipeline(tiny_model).step({"ego": frame})["ego"].control
    assert control.reason in ("obstacle", "emergency") and control.s1 < 3.5
    blind = copy.deepcopy(tiny_model)
    blind.cfg = dataclasses.replace(blind.cfg, controller=dataclasses.replace(blind.cfg.controller,
                                                                              lidar_obstacle_points=0))
    assert DrivePipeline(blind).step({"ego": frame})["ego"].control.s1 > 3.5


def test_with_lidar_detections_a_walker_the_object_map_does_not_see_is_tracked(tiny_model):
    """From the frame's points and from the inputs the service makes of them alike."""
    model = copy.deepcopy(tiny_model)
    model.cfg = model.cfg.replace(tracker={"detections": "lidar", "gate": 1.0, "max_age": 0.3})
    pipeline = DrivePipeline(model)
    rng = np.random.default_rng(0)
    ground = np.column_stack([rng.uniform(0, 25, (2000, 2)), np.zeros((2000, 2))])
    for k in range(20):
        frame = _frame(k * NS, 1)
        t = k * NS * 1e-9
        walker = [(10.0 - frame.pose[0] + dx, -3.0 + 1.5 * t + dy, z, 0.5)
                  for dx in (-0.2, 0.0, 0.2) for dy in (-0.2, 0.0, 0.2) for z in (0.5, 1.0, 1.5)]
        points = np.vstack([ground, walker]).astype(np.float32)
        if k % 2:  # as the service gives it: the scan's inputs made as it arrived, no points in the frame
            frame.lidar, parts = None, {"ego": {"lidar": pipeline.sensor_inputs("lidar", points)}}
        else:
            frame.lidar, parts = points, None
        result = pipeline.step({"ego": frame}, parts)["ego"]
    assert len(result.detections) == 1 and result.detections[0, :2] == pytest.approx(
        (10.0 - frame.pose[0], -3.0 + 1.5 * t), abs=0.2)
    assert len(result.tracks) == 1 and result.tracks.velocity[0] == pytest.approx((0.0, 1.5), abs=0.3)


def test_lidar_detections_need_a_model_that_reads_the_lidar(tiny_cfg):
    from m2da.ablations import variant
    from m2da.model import build

    cfg = variant(tiny_cfg, "front").replace(tracker={"detections": "lidar"})
    with pytest.raises(ValueError, match=r"tracker.detections='lidar' needs a model that reads the LiDAR; "
                                         r"this one reads \('front', 'front_signals'\)"):
        DrivePipeline(build(cfg))
