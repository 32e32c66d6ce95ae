"""The service process's core: subscribe to every vehicle's sensors, assemble frames, run
the drive pipeline on the frames that are ready (batched across vehicles), publish each
vehicle's plan, traffic, attention, objects and, last, control.

Threads: Zenoh's callbacks decode parts and hand them to the FrameAssembler; the thread
that calls run() takes ready frames, expires late ones and runs the model. Bad input never stops it:
a payload that does not decode is counted and logged; a frame whose values are unusable
gets a 'bad_input' brake.
"""

from __future__ import annotations

import json
import logging
import threading
import time

import numpy as np
import zenoh

from client import foxglove
from client.client import OUTPUT_ENCODINGS
from client.errors import DecodeError, WireError
from client.keys import CAMERAS, SENSOR_TOPICS, Keys
from client.messages import Control, Plan, State, Traffic
from m2da.pipeline import DrivePipeline, Frame, Result
from m2da.preprocess import SensorError

from .assembly import FrameAssembler, PendingFrame
from .config import ServiceConfig
from .stats import Latencies

log = logging.getLogger("m2da.service")
WAYPOINT_DT = 0.5  # s between the model's waypoints
CALLBACK_GRACE_S = 0.005


class Service:
    """start(session) declares the subscribers, liveliness token and info queryable;
    run(stop) serves on the calling thread until `stop` is set (the model runs fastest on
    the main thread); close() undeclares everything (the caller closes the session)."""

    def __init__(self, cfg: ServiceConfig, pipeline: DrivePipeline, checkpoint: dict):
        self.cfg = cfg
        self.pipeline = pipeline
        self.checkpoint = checkpoint
        self.keys = Keys(cfg.namespace)
        self.assembler = FrameAssembler(cfg.deadline_ms / 1e3)
        self.cond = threading.Condition()
        self.latencies = Latencies()
        self.counters = {"parts": 0, "rejected": 0, "frames": 0, "batches": 0, "stale_input": 0, "bad_input": 0}
        self.batch_sizes: dict[int, int] = {}
        self.rejected_by: dict[str, int] = {}
        self.last_error = ""
        self.vehicles: set[str] = set()  # those served so far
        self.min_side = {"left": pipeline.cfg.camera.side_resize, "front": pipeline.cfg.camera.front_resize,
                         "right": pipeline.cfg.camera.side_resize}
        self._publishers: dict[str, dict[str, zenoh.Publisher]] = {}
        self._declared = []
        self.started = time.time()

    # ---- lifecycle -------------------------------------------------------------------------

    def start(self, session: zenoh.Session) -> None:
        self.session = session
        self._declared = [
            # one subscriber per sensor: Zenoh runs their callbacks concurrently, so the parts
            # of a frame are decoded and cropped in parallel (OpenCV and numpy release the GIL)
            *(session.declare_subscriber(self.keys.all_vehicles(topic), self._on_sample) for topic in SENSOR_TOPICS),
            session.declare_subscriber(self.keys.all_vehicles("sensor/**"), self._on_unknown_sensor),
            session.declare_queryable(self.keys.info(self.cfg.service_id), self._on_info),
            session.liveliness().declare_token(self.keys.service(self.cfg.service_id)),
        ]
        log.info("serving %s/* as %s", self.cfg.namespace, self.keys.service(self.cfg.service_id))

    def close(self) -> None:
        for entity in reversed(self._declared):
            entity.undeclare()
        for pubs in self._publishers.values():
            for pub in pubs.values():
                pub.undeclare()
        self._declared, self._publishers = [], {}

    # ---- input -----------------------------------------------------------------------------

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Decode a part and make its model input right away (crops, BEV), so that when a
        frame's last part arrives little work is left; then hand it to the assembler."""
        t0 = time.perf_counter()
        key = str(sample.key_expr)
        try:
            vehicle, topic = self.keys.parse(key)
            stamp, value = self.decode(topic, str(sample.encoding), sample.payload.to_bytes())
        except WireError as exc:
            self._reject(key, exc)
            return
        t1 = time.perf_counter()
        sensor = topic.rsplit("/", 1)[-1]  # camera name, "lidar" or "state"
        try:
            if sensor in self.pipeline.sensors:  # else: the state, or unread by this model
                value = self.pipeline.sensor_inputs(sensor, value)
        except SensorError as exc:
            value = SensorError(f"vehicle {vehicle!r}: {exc}")  # its frame gets a bad_input brake
        t2 = time.perf_counter()
        with self.cond:
            self.counters["parts"] += 1
            self.assembler.add(vehicle, topic, stamp, value, time.monotonic(),
                               {"decode_ms": (t1 - t0) * 1e3, "input_ms": (t2 - t1) * 1e3})
            self.cond.notify()

    def _on_unknown_sensor(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            self.keys.parse(key)
        except WireError as exc:
            self._reject(key, exc)

    def decode(self, topic: str, encoding: str, payload: bytes) -> tuple[int, object]:
        """One sensor part -> (stamp, value); raises WireError subclasses."""
        if topic.startswith("sensor/camera/"):
            return foxglove.decode_image(encoding, payload, self.min_side[topic.rsplit("/", 1)[1]])
        expected = foxglove.POINT_CLOUD if topic == "sensor/lidar" else State.encoding()
        if encoding != expected:
            raise DecodeError(f"{topic}: encoding {encoding!r}, expected {expected!r}")
        if topic == "sensor/lidar":
            return foxglove.decode_pointcloud(payload)
        state = State.decode(payload)
        return state.stamp, state

    def _reject(self, key: str, exc: Exception) -> None:
        with self.cond:
            self.counters["rejected"] += 1
            kind = type(exc).__name__
            self.rejected_by[kind] = self.rejected_by.get(kind, 0) + 1
            self.last_error = f"{key}: {exc}"
            n = self.counters["rejected"]
        if n <= 10 or n % 100 == 0:
            log.warning("rejected %s (%d so far): %s", key, n, exc)

    # ---- the worker ------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Serve until `stop` is set (checked at least every 0.2 s)."""
        while not stop.is_set():
            with self.cond:
                while not stop.is_set() and not self.assembler.has_ready():
                    deadline, now = self.assembler.next_deadline(), time.monotonic()
                    if deadline is not None and deadline <= now:
                        break
                    self.cond.wait(min(deadline - now, 0.2) if deadline is not None else 0.2)
                if not self.assembler.has_ready() and self.assembler.next_deadline() is not None:
                    # parts may sit in Zenoh's queue, their callbacks held up while the model ran:
                    # let them in before calling a frame stale
                    self.cond.wait(CALLBACK_GRACE_S)
                stale = self.assembler.expire(time.monotonic())
                batch = self.assembler.take(self.cfg.max_batch)
            for frame in stale:
                log.warning("vehicle %s frame %d: %s did not arrive within %.0f ms: stale_input brake",
                            frame.vehicle, frame.stamp, frame.missing(), self.cfg.deadline_ms)
                self._publish_brake(frame, "stale_input")
            if batch:
                try:
                    self._serve(batch)
                except Exception:  # a bug must not take the service down; it is logged with its trace
                    log.exception("serving a batch of %d failed", len(batch))
                    for frame in batch:
                        self._publish_brake(frame, "bad_input")

    def _serve(self, batch: list[PendingFrame]) -> None:
        taken = time.monotonic()
        good = []
        for pending in batch:
            errors = [v for v in pending.parts.values() if isinstance(v, SensorError)]
            if errors:
                self._bad_input(pending, errors[0])
            else:
                good.append(pending)
        frames = {p.vehicle: _frame(p) for p in good}
        inputs = {p.vehicle: _inputs(p) for p in good}
        try:
            results = self.pipeline.step(frames, inputs) if good else {}
        except SensorError:  # find the culprit(s); serve the rest one by one
            results = {}
            for pending in good:
                try:
                    results.update(self.pipeline.step({pending.vehicle: frames[pending.vehicle]},
                                                      {pending.vehicle: inputs[pending.vehicle]}))
                except SensorError as exc:
                    self._bad_input(pending, exc)
        with self.cond:
            self.counters["batches"] += 1
            self.vehicles.update(p.vehicle for p in batch)
            self.batch_sizes[len(batch)] = self.batch_sizes.get(len(batch), 0) + 1
        for pending in batch:
            if pending.vehicle in results:
                self._publish_result(pending, results[pending.vehicle], taken)

    # ---- output ----------------------------------------------------------------------------

    def _publisher(self, vehicle: str, topic: str) -> zenoh.Publisher:
        pubs = self._publishers.setdefault(vehicle, {})
        if topic not in pubs:
            pubs[topic] = self.session.declare_publisher(self.keys.vehicle(vehicle, topic),
                                                         encoding=zenoh.Encoding(OUTPUT_ENCODINGS[topic]))
        return pubs[topic]

    def _publish_result(self, pending: PendingFrame, result: Result, taken: float) -> None:
        """Encode and publish the frame's outputs, then its control (which lists them and
        carries the frame's timings, publish_ms included)."""
        t0 = time.perf_counter()
        stamp, c = result.stamp, result.control
        payloads = {
            # unrounded: `m2da-mcap controller` steps the controller again on it, and a plan to 0.1 mm
            # flipped a brake at its threshold on `long10` route 8
            "plan": Plan(stamp, result.waypoints.tolist(), WAYPOINT_DT).encode(),
            "traffic": Traffic(stamp, **{k: float(v) for k, v in result.traffic.items()}).encode(),
            "objects": foxglove.encode_objects(foxglove.Agents(
                stamp, result.detections, result.tracks.ids, result.tracks.boxes, result.tracks.velocity,
                result.tracks.predicted, result.tracks.missed)),
        }
        if result.attention is not None:
            payloads["attention"] = foxglove.encode_attention(stamp, result.attention)
        for topic, payload in payloads.items():
            self._publisher(pending.vehicle, topic).put(payload)
        timings = {**pending.cost_ms, "wait_ms": (taken - pending.first) * 1e3,
                   **{k: v for k, v in result.timings.items() if k.endswith("_ms")},
                   "publish_ms": (time.perf_counter() - t0) * 1e3}
        control = Control(stamp, float(c.steer), float(c.throttle), float(c.brake), c.reason, float(c.target_speed),
                          list(payloads), timings)
        self._publisher(pending.vehicle, "control").put(control.encode())
        with self.cond:
            self.counters["frames"] += 1
            self.latencies.add(**timings, service_ms=(time.monotonic() - pending.first) * 1e3)

    def _bad_input(self, pending: PendingFrame, exc: SensorError) -> None:
        log.warning("frame %d: %s: bad_input brake", pending.stamp, exc)
        with self.cond:
            self.last_error = str(exc)
        self._publish_brake(pending, "bad_input")

    def _publish_brake(self, pending: PendingFrame, reason: str) -> None:
        with self.cond:
            self.counters[reason] += 1
        self._publisher(pending.vehicle, "control").put(Control.brake_for(pending.stamp, reason).encode())

    # ---- info ------------------------------------------------------------------------------

    def info(self) -> dict:
        with self.cond:
            return {
                "service_id": self.cfg.service_id, "namespace": self.cfg.namespace,
                "uptime_s": time.time() - self.started,
                "checkpoint": self.checkpoint, "model": self.pipeline.cfg.to_dict(),
                "precision": self.cfg.precision, "device": self.cfg.device, "threads": self.cfg.threads,
                "deadline_ms": self.cfg.deadline_ms, "max_batch": self.cfg.max_batch,
                "counters": dict(self.counters), "assembly": vars(self.assembler.counters).copy(),
                "batch_sizes": {str(k): v for k, v in sorted(self.batch_sizes.items())},
                "rejected_by": dict(self.rejected_by), "last_error": self.last_error,
                "vehicles": sorted(self.vehicles), "latency_ms": self.latencies.summary(),
            }

    def _on_info(self, query: zenoh.Query) -> None:
        query.reply(self.keys.info(self.cfg.service_id), json.dumps(self.info()),
                    encoding=zenoh.Encoding("application/json"))


def _frame(pending: PendingFrame) -> Frame:
    """The frame's state; its sensors travel as model inputs already made (see _inputs)."""
    state: State = pending.parts["state"]
    return Frame(pending.stamp, None, None, None, None, float(state.speed),
                 np.asarray(state.target_point, np.float32), tuple(state.pose))


def _inputs(pending: PendingFrame) -> dict[str, np.ndarray]:
    inputs = {c: pending.parts[f"sensor/camera/{c}"] for c in CAMERAS}
    inputs["lidar"] = pending.parts["sensor/lidar"]
    return inputs
