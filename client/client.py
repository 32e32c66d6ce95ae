"""M2DAClient: a vehicle's side of the wire. Publish a sensor frame; receive the service's
plan, control, attention, objects and traffic for that frame.

    with M2DAClient("ego", zenoh_config(connect=["tcp/127.0.0.1:7447"])) as c:
        c.wait_for_service(10)
        c.send(frame)                       # Frame: stamp, images, lidar, state
        response = c.wait(frame.stamp, 0.5) # None on timeout
    # or: c.on_response(callback); c.latest()

A frame's control lists the other parts the service sent for it; the response of a stamp
is complete when the control and those parts have arrived (in any order). Outputs that do not decode are counted in
`errors` and never reach the caller.
"""

from __future__ import annotations

import json
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import zenoh

from . import foxglove
from .keys import CAMERAS, Keys
from .messages import Control, Plan, State, Traffic
from .session import open_session

KEEP_PENDING = 64  # stamps whose partial answers are kept
MATCH_POLL_S = 0.01  # how often wait_for_service looks for the service's subscriptions


@dataclass
class Frame:
    """One sensor frame: images name -> HxWx3 uint8 RGB (left, front, right); lidar (N, 4)
    float32 ego frame; state with the same stamp (ns)."""

    stamp: int
    images: dict[str, np.ndarray]
    lidar: np.ndarray
    state: State


@dataclass
class Response:
    """The service's answer to one frame; parts the service did not send are None.
    received: time.perf_counter() when it became complete (0 for a partial answer)."""

    stamp: int
    control: Control | None = None
    plan: Plan | None = None
    traffic: Traffic | None = None
    attention: np.ndarray | None = None
    objects: foxglove.Agents | None = None
    received: float = 0.0
    payloads: dict[str, bytes] = field(default_factory=dict)  # topic -> the bytes as received


@dataclass
class ClientErrors:
    count: int = 0
    last: str = ""
    by_topic: dict[str, int] = field(default_factory=dict)


def encode_frame(frame: Frame, jpeg: bool = False, jpeg_quality: int = 90) -> dict[str, bytes]:
    """A sensor frame's payloads by topic (see `sensor_encodings` for their encodings)."""
    missing = [c for c in CAMERAS if c not in frame.images]
    if missing:
        raise ValueError(f"frame {frame.stamp}: cameras {missing} missing")
    if frame.state.stamp != frame.stamp:
        raise ValueError(f"frame {frame.stamp}: state stamp {frame.state.stamp} differs")
    out = {}
    for c in CAMERAS:
        image = frame.images[c]
        out[f"sensor/camera/{c}"] = foxglove.encode_jpeg_image(frame.stamp, image, c, jpeg_quality) if jpeg \
            else foxglove.encode_raw_image(frame.stamp, image, c)
    out["sensor/lidar"] = foxglove.encode_pointcloud(frame.stamp, frame.lidar)
    out["state"] = frame.state.encode()
    return out


def sensor_encodings(jpeg: bool = False) -> dict[str, str]:
    """Zenoh encoding of each sensor topic."""
    image = foxglove.COMPRESSED_IMAGE if jpeg else foxglove.RAW_IMAGE
    return {**{f"sensor/camera/{c}": image for c in CAMERAS}, "sensor/lidar": foxglove.POINT_CLOUD,
            "state": State.encoding()}


OUTPUT_ENCODINGS = {"plan": Plan.encoding(), "traffic": Traffic.encoding(), "control": Control.encoding(),
                    "attention": foxglove.RAW_IMAGE, "objects": foxglove.SCENE_UPDATE}


def _stamped(decode):
    """A decoder returning a message with .stamp -> one returning (stamp, message)."""
    def run(payload: bytes):
        message = decode(payload)
        return message.stamp, message
    return run


_DECODERS = {  # topic -> payload -> (stamp, value)
    "plan": _stamped(Plan.decode),
    "traffic": _stamped(Traffic.decode),
    "attention": foxglove.decode_attention,
    "objects": _stamped(foxglove.decode_objects),
    "control": _stamped(Control.decode),
}


def _complete(response: Response) -> bool:
    c = response.control
    return c is not None and all(getattr(response, part) is not None for part in c.parts)


class M2DAClient:
    """One vehicle. `session_or_config`: an open zenoh.Session (not closed by the client) or
    a zenoh.Config (the client opens and closes its session). jpeg: send CompressedImage.
    block: when the network queue is full, wait instead of dropping the sensor message
    (Zenoh's default, right for a car that must not fall behind): for lockstep drives and
    replays, where a dropped camera or LiDAR message loses the frame's answer and, with it,
    the DA state the next frames start from."""

    def __init__(self, vehicle: str, session_or_config, namespace: str = "m2da", jpeg: bool = False,
                 jpeg_quality: int = 90, block: bool = False):
        self.keys = Keys(namespace)
        self.vehicle = vehicle
        self.keys.vehicle(vehicle, "state")  # validates the id
        if not 1 <= jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality={jpeg_quality}: expected 1..100")
        self.jpeg, self.jpeg_quality = jpeg, jpeg_quality
        own = isinstance(session_or_config, zenoh.Config)
        self.session = open_session(session_or_config) if own else session_or_config
        self._own_session = own
        self._lock = threading.Condition()
        self._pending: OrderedDict[int, Response] = OrderedDict()
        self._done: OrderedDict[int, Response] = OrderedDict()
        self._latest: Response | None = None
        self._callbacks = []
        self._services: set[str] = set()
        self.errors = ClientErrors()
        congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        self._pubs = {topic: self.session.declare_publisher(self.keys.vehicle(vehicle, topic),
                                                            encoding=zenoh.Encoding(encoding),
                                                            congestion_control=congestion)
                      for topic, encoding in sensor_encodings(jpeg).items()}
        self._subs = [self.session.declare_subscriber(self.keys.vehicle(vehicle, topic),
                                                      lambda s, t=topic: self._receive(t, s))
                      for topic in _DECODERS]
        self._alive = self.session.liveliness().declare_subscriber(self.keys.services(), self._liveliness,
                                                                   history=True)

    # ---- sending ---------------------------------------------------------------------------

    def encode(self, frame: Frame) -> dict[str, bytes]:
        """The frame's payloads by topic, exactly as `send` publishes them."""
        return encode_frame(frame, self.jpeg, self.jpeg_quality)

    def send(self, frame: Frame) -> None:
        self.publish(self.encode(frame))

    def publish(self, payloads: dict[str, bytes]) -> None:
        """Publish encoded sensor payloads by topic (see `encode`)."""
        for topic, payload in payloads.items():
            self._pubs[topic].put(payload)

    # ---- receiving -------------------------------------------------------------------------

    def _receive(self, topic: str, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        try:
            stamp, value = _DECODERS[topic](payload)
        except Exception as exc:  # DecodeError, or anything a hostile payload provokes: counted, never raised
            with self._lock:
                self.errors.count += 1
                self.errors.last = f"{sample.key_expr}: {type(exc).__name__}: {exc}"
                self.errors.by_topic[topic] = self.errors.by_topic.get(topic, 0) + 1
            return
        callbacks = []
        with self._lock:
            response = self._pending.get(stamp)
            if response is None:
                response = self._pending[stamp] = Response(stamp)
                while len(self._pending) > KEEP_PENDING:
                    self._pending.popitem(last=False)
            setattr(response, topic, value)
            response.payloads[topic] = payload
            if _complete(response):
                response.received = time.perf_counter()
                del self._pending[stamp]
                self._done[stamp] = response
                while len(self._done) > KEEP_PENDING:
                    self._done.popitem(last=False)
                if self._latest is None or stamp >= self._latest.stamp:
                    self._latest = response
                callbacks = list(self._callbacks)
                self._lock.notify_all()
        for callback in callbacks:
            callback(response)

    def wait(self, stamp: int, timeout: float, while_served: bool = False) -> Response | None:
        """Block until the answer of `stamp` is complete. After `timeout` seconds: what has
        arrived if that includes the control, else None. while_served: give up as soon as no
        service is up (the last one's liveliness token went: it exited, or its host is lost)."""
        deadline = time.monotonic() + timeout
        with self._lock:
            while stamp not in self._done:
                left = deadline - time.monotonic()
                if left <= 0 or (while_served and not self._services):
                    partial = self._pending.get(stamp)
                    return self._pending.pop(stamp) if partial is not None and partial.control else None
                self._lock.wait(left)
            return self._done.pop(stamp)

    def on_response(self, callback) -> None:
        """Call `callback(Response)` from Zenoh's thread whenever a frame's control arrives."""
        with self._lock:
            self._callbacks.append(callback)

    def latest(self) -> Response | None:
        """The answer with the newest stamp received so far."""
        with self._lock:
            return self._latest

    # ---- the service -----------------------------------------------------------------------

    def _liveliness(self, sample: zenoh.Sample) -> None:
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._services.add(str(sample.key_expr))
            else:
                self._services.discard(str(sample.key_expr))
            self._lock.notify_all()

    @property
    def services(self) -> set[str]:
        """Liveliness keys of the services that are up now."""
        with self._lock:
            return set(self._services)

    def wait_for_service(self, timeout: float) -> bool:
        """True once a service is up and its subscriptions have reached every sensor publisher
        of this client: a frame sent before that can lose a part on the way (no subscriber is
        known yet, so Zenoh sends it nowhere) and be answered with a `stale_input` brake.
        False if that has not happened within `timeout` seconds."""
        deadline = time.monotonic() + timeout
        with self._lock:
            while not self._services:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._lock.wait(left)
        while not all(pub.matching_status.matching for pub in self._pubs.values()):
            if time.monotonic() >= deadline:
                return False
            time.sleep(MATCH_POLL_S)
        return True

    def info(self, timeout: float = 2.0) -> list[dict]:
        """Every reachable service's `info` (model, checkpoint digest, counters, latencies)."""
        out = []
        for reply in self.session.get(self.keys.info(), timeout=timeout):
            if reply.ok is not None:
                try:
                    out.append(json.loads(reply.ok.payload.to_bytes()))
                except ValueError as exc:
                    self.errors.last = f"info reply from {reply.ok.key_expr} is not JSON: {exc}"
        return out

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._alive.undeclare()
        for pub in self._pubs.values():
            pub.undeclare()
        if self._own_session:
            self.session.close()

    def __enter__(self) -> M2DAClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
