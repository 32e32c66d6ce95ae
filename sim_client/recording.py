"""MCAP recording of a drive: the bytes that travel, with their schemas, plus the truth.

Topics: the wire's own keys for every sensor message as sent and every service output as
received (same bytes, same schema: foxglove protobuf or our JSON schema), and

    truth/ego_pose     foxglove FrameTransform world -> ego, each step
    truth/actors       foxglove SceneUpdate, world frame: actors within TRUTH_RADIUS of the ego
    truth/route        m2da.Route (once)         truth/lights   m2da.Lights (when they change)
    events/infraction  m2da.Infraction           results/route  m2da.RouteResult (at the end)

Log and publish times are the sensor stamp (ns of simulation time) the message belongs to.
The writer finishes its chunk at least every `flush_every_s` of wall time, so a drive killed
at any moment loses about that much; `m2da-mcap recover` rebuilds the index of such a file.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from importlib import metadata as package_metadata
from pathlib import Path

import foxglove_schemas_protobuf.FrameTransform_pb2 as frame_transform_pb2
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pb2
from mcap.writer import CompressionType, Writer

from client import foxglove
from client.client import OUTPUT_ENCODINGS, encode_frame, sensor_encodings
from client.keys import Keys
from client.messages import JSON_MESSAGES, JsonMessage, schema

from .sensors import light_states
from .service_agent import wire_frame

PROTOBUF_TYPES = {cls.DESCRIPTOR.full_name: cls for cls in (
    foxglove.RawImage, foxglove.CompressedImage, foxglove.PointCloud, SceneUpdate, frame_transform_pb2.FrameTransform)}
TRUTH_RADIUS = 60.0  # m
KIND_COLOURS = {"vehicle": (0.9, 0.2, 0.2, 0.6), "pedestrian": (0.9, 0.9, 0.1, 0.8), "static": (0.5, 0.5, 0.5, 0.6)}


@dataclass
class Route(JsonMessage):
    """The route: points (N, 2) world m, 1 m apart; its id and length (m)."""

    stamp: int
    route_id: str
    points: list[list[float]]
    length: float

    MAX_BYTES = 16 * 1024 * 1024
    SCHEMA = schema("Route", {"route_id": {"type": "string"}, "length": {"type": "number", "minimum": 0},
                              "points": {"type": "array", "maxItems": 1_000_000,
                                         "items": {"type": "array", "items": {"type": "number"},
                                                   "minItems": 2, "maxItems": 2}}})


@dataclass
class Lights(JsonMessage):
    """Traffic-light states: [junction id, road id, 'red' | 'yellow' | 'green'] each."""

    stamp: int
    lights: list[list]

    SCHEMA = schema("Lights", {"lights": {"type": "array", "maxItems": 10_000,
                                          "items": {"type": "array", "minItems": 3, "maxItems": 3}}})


@dataclass
class Infraction(JsonMessage):
    """One infraction as the scorer counted it: its kind (leaderboard name) and text."""

    stamp: int
    kind: str
    text: str

    SCHEMA = schema("Infraction", {"kind": {"type": "string"}, "text": {"type": "string", "maxLength": 1000}})


@dataclass
class RouteResult(JsonMessage):
    """The route's leaderboard record (scores, infractions, status, meta) and, when the
    service drove, how its tracked agents compared with the truth."""

    stamp: int
    record: dict = field(default_factory=dict)

    SCHEMA = schema("RouteResult", {"record": {"type": "object"}})


SIM_MESSAGES = {cls.SCHEMA["$id"]: cls for cls in (Route, Lights, Infraction, RouteResult)}
ALL_JSON = {**JSON_MESSAGES, **SIM_MESSAGES}


def file_descriptor_set(cls) -> bytes:
    """The FileDescriptorSet of a protobuf message type and everything it imports."""
    fds, seen = descriptor_pb2.FileDescriptorSet(), set()

    def add(fd):
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        proto = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(proto)
        fds.file.append(proto)

    add(cls.DESCRIPTOR.file)
    return fds.SerializeToString()


def software_version() -> str:
    try:
        return package_metadata.version("m2da-drive")
    except package_metadata.PackageNotFoundError:
        return "unknown"


class Recorder:
    """record(topic, encoding, payload, stamp) with a Zenoh encoding string names the schema:
    'application/protobuf;foxglove.X' or 'application/json;m2da.Y'."""

    def __init__(self, path: str | Path, flush_every_s: float = 1.0, compression: str = "zstd"):
        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in kinds:
            raise ValueError(f"compression={compression!r}: expected one of {sorted(kinds)}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=4 * 1024 * 1024, compression=kinds[compression])
        self._writer.start(profile="", library=f"m2da-drive/{software_version()}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.flush_every_s = flush_every_s
        self._flushed = time.monotonic()
        self.bytes_in = 0
        self.seconds = 0.0  # wall time spent recording

    def _channel(self, topic: str, encoding: str) -> int:
        if topic in self._channels:
            return self._channels[topic]
        kind, _, name = encoding.partition(";")
        if kind == "application/protobuf" and name in PROTOBUF_TYPES:
            schema_data, schema_encoding, message_encoding = file_descriptor_set(PROTOBUF_TYPES[name]), "protobuf", \
                "protobuf"
        elif kind == "application/json" and name in ALL_JSON:
            schema_data, schema_encoding, message_encoding = json.dumps(ALL_JSON[name].SCHEMA).encode(), \
                "jsonschema", "json"
        else:
            raise ValueError(f"topic {topic!r}: encoding {encoding!r} has no known schema")
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(name, schema_encoding, schema_data)
        self._channels[topic] = self._writer.register_channel(topic, message_encoding, self._schemas[name])
        return self._channels[topic]

    def record(self, topic: str, encoding: str, payload: bytes, stamp: int) -> None:
        t0 = time.perf_counter()
        self._writer.add_message(self._channel(topic, encoding), log_time=stamp, data=payload, publish_time=stamp)
        self.bytes_in += len(payload)
        if time.monotonic() - self._flushed >= self.flush_every_s:
            self.flush()
        self.seconds += time.perf_counter() - t0

    def record_json(self, topic: str, message: JsonMessage) -> None:
        self.record(topic, message.encoding(), message.encode(), message.stamp)

    def record_truth(self, world, stamp: int) -> None:
        """The ego's pose and the actors near it."""
        ego = world.ego
        ft = frame_transform_pb2.FrameTransform(parent_frame_id="world", child_frame_id=foxglove.EGO_FRAME)
        ft.timestamp.seconds, ft.timestamp.nanos = divmod(stamp, 1_000_000_000)
        ft.translation.x, ft.translation.y = ego.x, ego.y
        ft.rotation.z, ft.rotation.w = math.sin(ego.yaw / 2), math.cos(ego.yaw / 2)
        self.record("truth/ego_pose", "application/protobuf;foxglove.FrameTransform", ft.SerializeToString(), stamp)
        boxes, kinds, velocity, ids = world.actor_arrays()
        msg = SceneUpdate()
        for box, kind, vel, actor_id in zip(boxes, kinds, velocity, ids):
            if math.hypot(box[0] - ego.x, box[1] - ego.y) > TRUTH_RADIUS:
                continue
            colour = KIND_COLOURS.get(kind, (0.6, 0.6, 0.6, 0.6))
            entity = foxglove.add_box_entity(msg, stamp, f"actor/{int(actor_id)}", box, colour, "world")
            for key, value in (("kind", kind), ("vx", repr(float(vel[0]))), ("vy", repr(float(vel[1])))):
                entity.metadata.add(key=key, value=value)
        self.record("truth/actors", foxglove.SCENE_UPDATE, msg.SerializeToString(), stamp)

    def add_metadata(self, name: str, values: dict) -> None:
        self._writer.add_metadata(name, {k: str(v) for k, v in values.items()})

    def flush(self) -> None:
        """Finish the chunk in progress and push it to the file."""
        self._writer.flush()
        self._flushed = time.monotonic()

    def close(self) -> None:
        self._writer.finish()
        self._file.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class DriveLog:
    """What run_route records of one drive: per frame the sensors as sent (or, for a
    privileged agent, as a vehicle would send them), the service's answers as received,
    the truth; infractions as they happen; the record at the end."""

    def __init__(self, recorder: Recorder, spec: dict, route, namespace: str = "m2da", vehicle: str = "ego",
                 jpeg: bool = False):
        self.recorder, self.jpeg = recorder, jpeg
        self.keys, self.vehicle = Keys(namespace), vehicle
        self.infractions: dict[str, int] = {}
        self.lights = None
        self.answered = -1
        recorder.record_json("truth/route", Route(0, spec["route_id"], route.points.round(3).tolist(),
                                                  float(route.length)))

    def frame(self, world, frame, agent) -> None:
        """After the agent acted on `frame` (the world not yet stepped)."""
        stamp = frame.stamp
        if getattr(agent, "last_stamp", None) == stamp:  # the bytes the agent sent
            payloads, jpeg = agent.last_payloads, agent.client.jpeg
        else:
            payloads, jpeg = encode_frame(wire_frame(frame), self.jpeg), self.jpeg
        for topic, encoding in sensor_encodings(jpeg).items():
            self.recorder.record(self.keys.vehicle(self.vehicle, topic), encoding, payloads[topic], stamp)
        self.recorder.record_truth(world, stamp)
        lights = sorted([j, r, state] for (j, r), state in light_states(world).items())
        if lights != self.lights:
            self.recorder.record_json("truth/lights", Lights(stamp, lights))
            self.lights = lights
        response = getattr(agent, "last_response", None)
        if response is not None and response.stamp > self.answered:
            for topic, payload in response.payloads.items():
                self.recorder.record(self.keys.vehicle(self.vehicle, topic), OUTPUT_ENCODINGS[topic], payload,
                                     response.stamp)
            self.answered = response.stamp

    def step_done(self, scorer, stamp: int) -> None:
        for kind, texts in scorer.infractions.items():
            for text in texts[self.infractions.get(kind, 0):]:
                self.recorder.record_json("events/infraction", Infraction(stamp, kind, text))
            self.infractions[kind] = len(texts)

    def end(self, record: dict, stamp: int) -> None:
        self.recorder.record_json("results/route", RouteResult(stamp, record))
        self.recorder.flush()
