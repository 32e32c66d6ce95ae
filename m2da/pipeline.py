"""The per-vehicle drive pipeline: frame in, plan, control and perception out.

preprocess -> DA (ConvGRU state kept per vehicle) -> LVAFusion + transformer -> object
decoding (or the LiDAR's clusters, `tracker.detections`) -> tracking -> controller, which
also brakes for the LiDAR's occupied cells.
Frames of several vehicles given together run as one batched forward. The service adds
only transport and frame assembly around this; tests and bridges run it in-process.

    pipe = DrivePipeline.from_checkpoint("ckpt.safetensors", precision="bf16")
    results = pipe.step({"ego": frame})   # {"ego": Result}
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from . import objects
from .agents import Agents
from .checkpoint import load
from .controller import Control, Controller
from .free_space import scan_free
from .model import M2DA, for_inference
from .preprocess import SensorError, center_crop, lidar_bev, signal_band, static_obstacles
from .tracking import Tracks

FREE_CELLS = "lidar_free"  # a sample's key for the cells its LiDAR scan saw free (`sensor_inputs`)


@dataclass
class Frame:
    """One vehicle's sensors at one stamp (integer ns). Images HxWx3 uint8 RGB (left, front,
    right cameras); lidar (N, 4) float32 [x, y, z, intensity] in the ego frame; speed m/s;
    target_point (2,) m in the ego frame; pose (x, y, yaw) in the world (m, rad). A sensor
    may be None when its model input is given to `step` ready-made."""

    stamp: int
    left: np.ndarray
    front: np.ndarray
    right: np.ndarray
    lidar: np.ndarray
    speed: float
    target_point: np.ndarray
    pose: tuple[float, float, float]


@dataclass
class Result:
    """What the pipeline answers for a frame. waypoints (W, 2) m ego frame; traffic
    probabilities by name; attention (f, f) float32 in [0, 1] (None without DA);
    detections (N, 7) from the object map or the LiDAR's clusters (`tracker.detections`);
    tracks after this frame; timings in ms."""

    stamp: int
    waypoints: np.ndarray
    control: Control
    traffic: dict[str, float]
    attention: np.ndarray | None
    detections: np.ndarray
    tracks: Tracks
    timings: dict[str, float] = field(default_factory=dict)


class _Vehicle:
    def __init__(self, model: M2DA):
        self.da_hidden: torch.Tensor | None = None
        self.agents = Agents(model.cfg)
        self.controller = Controller(model.cfg.controller)
        self.stamp: int | None = None


class DrivePipeline:
    def __init__(self, model: M2DA, precision: str = "fp32", device: str = "cpu", domain: str = "sim",
                 forget_after_s: float = 2.0):
        """forget_after_s: a vehicle whose frame is stamped more than this after its last one
        starts afresh (it went away and came back), as does one whose stamps go back (a new
        route). Stamps, not wall time: a slow forward or a lockstep simulator waiting for it is
        no silence of the car's."""
        if not forget_after_s > 0:
            raise ValueError(f"forget_after_s={forget_after_s!r}: expected > 0")
        self.cfg = model.cfg
        self.forget_after_ns = round(forget_after_s * 1e9)
        self.device = torch.device(device)
        self.model = for_inference(model, precision).to(self.device)
        self.domain = domain
        self.inputs = model.input_names()
        self.sensors = tuple(dict.fromkeys("front" if i == "front_signals" else i for i in self.inputs))
        if self.cfg.tracker.detections == "lidar" and "lidar" not in self.inputs:
            raise ValueError(f"tracker.detections='lidar' needs a model that reads the LiDAR; this one reads "
                             f"{self.inputs}")
        self.vehicles: dict[str, _Vehicle] = {}

    @classmethod
    def from_checkpoint(cls, path: str, precision: str = "fp32", device: str = "cpu",
                        domain: str = "sim", forget_after_s: float = 2.0) -> DrivePipeline:
        model, _ = load(path)
        return cls(model, precision, device, domain, forget_after_s)

    def camera_input(self, name: str, image: np.ndarray) -> np.ndarray:
        """One camera's model input: its crop, HxWx3 uint8 (front f x f, sides s x s)."""
        if not isinstance(image, np.ndarray):
            raise SensorError(f"camera {name!r} is missing")
        cam = self.cfg.camera
        resize, crop = (cam.front_resize, cam.front_crop) if name == "front" else (cam.side_resize, cam.side_crop)
        try:
            return center_crop(image, resize, crop)
        except SensorError as exc:
            raise SensorError(f"camera {name!r}: {exc}") from None

    def lidar_input(self, points: np.ndarray) -> np.ndarray:
        """The LiDAR's model input: the BEV histogram (2, rows, cols) float32."""
        if not isinstance(points, np.ndarray) or points.ndim != 2 or points.shape[1] < 3:
            raise SensorError(f"lidar of shape {getattr(points, 'shape', None)}: expected (N, 4) points")
        return lidar_bev(points, self.cfg.lidar)

    def sensor_inputs(self, name: str, value) -> dict[str, np.ndarray]:
        """One sensor's model inputs by input name: 'lidar' points -> its BEV (and, with
        `tracker.detections` 'lidar', the cells the scan saw free, FREE_CELLS, which the
        tracker takes and the model does not), a camera's image -> its crop, and the front
        camera's also its signal band when the model reads it."""
        if name == "lidar":
            inputs = {"lidar": self.lidar_input(value)}
            if self.cfg.tracker.detections == "lidar":
                inputs[FREE_CELLS] = scan_free(value, self.cfg.lidar)
            return inputs
        inputs = {name: self.camera_input(name, value)}
        if name == "front" and "front_signals" in self.inputs:
            inputs["front_signals"] = signal_band(value, self.cfg.camera)
        return inputs

    def prepare(self, vehicle: str, frame: Frame, parts: dict[str, dict] | None = None) -> dict:
        """Validate a frame and turn it into model inputs (numpy, one sample), only for the
        sensors the model reads (an ablation variant may take fewer). `parts`: per sensor, its
        inputs made already (by `sensor_inputs`, e.g. as each sensor message arrived); the
        frame's own images and points are used for the others."""
        parts = parts or {}
        sample = {}
        try:
            for name in self.sensors:
                sample.update(parts[name] if name in parts else self.sensor_inputs(name, getattr(frame, name)))
        except SensorError as exc:
            raise SensorError(f"vehicle {vehicle!r}: {exc}") from None
        target = np.asarray(frame.target_point, dtype=np.float32)
        if target.shape != (2,) or not np.all(np.isfinite(target)):
            raise SensorError(f"vehicle {vehicle!r}: target_point={frame.target_point!r}: expected 2 finite numbers")
        if not math.isfinite(frame.speed) or len(frame.pose) != 3 or not all(map(math.isfinite, frame.pose)):
            raise SensorError(f"vehicle {vehicle!r}: speed={frame.speed!r} pose={frame.pose!r}: expected finite values")
        sample["target_point"] = target
        return sample

    def step(self, frames: dict[str, Frame], parts: dict[str, dict] | None = None) -> dict[str, Result]:
        """Run one batched forward for the given vehicles' frames and update their state.
        parts: per vehicle, model inputs made already (see `prepare`)."""
        t0 = time.perf_counter()
        ids = list(frames)
        samples = [self.prepare(v, frames[v], (parts or {}).get(v)) for v in ids]
        states = []
        for v in ids:
            state = self.vehicles.get(v)
            if state is None or (state.stamp is not None
                                 and not 0 < frames[v].stamp - state.stamp <= self.forget_after_ns):
                state = self.vehicles[v] = _Vehicle(self.model)  # new, time went back, or it was away
            states.append(state)
        free = [s.pop(FREE_CELLS, None) for s in samples]
        inputs = {}
        for key in samples[0]:
            batch = torch.from_numpy(np.stack([s[key] for s in samples])).to(self.device)
            if batch.dtype == torch.uint8:  # B x H x W x 3 -> B x 3 x H x W, channels-last in memory
                batch = batch.permute(0, 3, 1, 2).float().div_(255)
            inputs[key] = batch
        hidden = self._hidden(states) if self.model.attention is not None else None
        t1 = time.perf_counter()
        with torch.no_grad():
            out = self.model(inputs, da_hidden=hidden, domain=self.domain)
        out = {k: v.cpu() for k, v in out.items()}
        t2 = time.perf_counter()
        results = {}
        probs = out["objects"].numpy().copy()
        probs[..., 0] = 1 / (1 + np.exp(-probs[..., 0]))
        traffic = torch.sigmoid(out["traffic"]).numpy()
        min_points = self.cfg.controller.lidar_obstacle_points  # LiDAR cells that the safety program takes
        for i, (v, state) in enumerate(zip(ids, states)):
            frame = frames[v]
            if "da_hidden" in out:
                state.da_hidden = out["da_hidden"][i:i + 1]
            state.stamp = frame.stamp
            if self.cfg.tracker.detections == "lidar":
                detections, tracks = state.agents.track_lidar(samples[i]["lidar"], free[i], frame.speed,
                                                              frame.pose[2], frame.stamp)
            else:
                detections = objects.decode(probs[i], self.cfg.objects)
                tracks = state.agents.track(detections, frame.speed, frame.pose[2], frame.stamp)
            waypoints = out["waypoints"][i].numpy().astype(np.float64)
            static = static_obstacles(samples[i].get("lidar"), self.cfg.lidar, min_points)
            control = state.controller.step(waypoints, frame.speed, traffic[i], tracks, frame.stamp, static,
                                            frame.pose[2])
            attention = None
            if "attention" in out:
                p = out["attention"][i, 0].exp().numpy()
                attention = (p / max(p.max(), 1e-12)).astype(np.float32)
            results[v] = Result(frame.stamp, waypoints, control,
                                dict(zip(self.cfg.heads.traffic, map(float, traffic[i]))), attention,
                                detections, tracks)
        t3 = time.perf_counter()
        timings = {"preprocess_ms": (t1 - t0) * 1e3, "forward_ms": (t2 - t1) * 1e3,
                   "postprocess_ms": (t3 - t2) * 1e3, "batch": float(len(ids))}
        for r in results.values():
            r.timings = timings
        return results

    def _hidden(self, states: list[_Vehicle]) -> torch.Tensor | None:
        """Stack the vehicles' DA states; a vehicle on its first frame gets zeros (the GRU's start)."""
        known = [s.da_hidden for s in states if s.da_hidden is not None]
        if not known:
            return None
        zeros = torch.zeros_like(known[0])
        return torch.cat([s.da_hidden if s.da_hidden is not None else zeros for s in states]).to(self.device)
