"""Sensor data and perception as Foxglove protobuf messages (the standard foxglove schemas).

    cameras   RawImage 'rgb8' or CompressedImage 'jpeg'   HxWx3 uint8 RGB
    lidar     PointCloud, fields x, y, z, intensity float32, frame 'ego'   (N, 4) float32
    attention RawImage '32FC1'                             (h, w) float32 in [0, 1]
    objects   SceneUpdate: one entity per detection and per track, ego frame

The stamp (integer ns) travels in each message's `timestamp`. Decoders check sizes,
fields and shapes and raise DecodeError naming what is wrong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.message import DecodeError as ProtobufDecodeError

from .errors import DecodeError

RAW_IMAGE = "application/protobuf;foxglove.RawImage"
COMPRESSED_IMAGE = "application/protobuf;foxglove.CompressedImage"
POINT_CLOUD = "application/protobuf;foxglove.PointCloud"
SCENE_UPDATE = "application/protobuf;foxglove.SceneUpdate"
MAX_IMAGE_BYTES = 64 * 1024 * 1024
MAX_IMAGE_SIDE = 8192
MAX_CLOUD_BYTES = 64 * 1024 * 1024
MAX_SCENE_BYTES = 8 * 1024 * 1024
POINT_FIELDS = ("x", "y", "z", "intensity")
FLOAT32 = PackedElementField.NumericType.Value("FLOAT32")
EGO_FRAME = "ego"


def _parse(cls, payload: bytes, limit: int):
    name = cls.DESCRIPTOR.full_name
    if len(payload) > limit:
        raise DecodeError(f"{name}: payload of {len(payload)} bytes exceeds the limit of {limit}")
    try:
        return cls.FromString(bytes(payload))
    except ProtobufDecodeError as exc:
        raise DecodeError(f"{name}: malformed or truncated protobuf ({exc})") from None


def _stamp(msg) -> int:
    return msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos


def _set_stamp(msg, stamp: int) -> None:
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(int(stamp), 1_000_000_000)


# ---- images -------------------------------------------------------------------------------

def encode_raw_image(stamp: int, image: np.ndarray, frame_id: str) -> bytes:
    """HxWx3 uint8 RGB -> RawImage 'rgb8'."""
    _check_rgb(image)
    msg = RawImage(frame_id=frame_id, width=image.shape[1], height=image.shape[0], encoding="rgb8",
                   step=image.shape[1] * 3, data=np.ascontiguousarray(image).tobytes())
    _set_stamp(msg, stamp)
    return msg.SerializeToString()


def encode_jpeg_image(stamp: int, image: np.ndarray, frame_id: str, quality: int = 90) -> bytes:
    """HxWx3 uint8 RGB -> CompressedImage 'jpeg'."""
    _check_rgb(image)
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("OpenCV could not encode the image as JPEG")
    msg = CompressedImage(frame_id=frame_id, format="jpeg", data=data.tobytes())
    _set_stamp(msg, stamp)
    return msg.SerializeToString()


def decode_image(encoding: str, payload: bytes, min_side: int = 0) -> tuple[int, np.ndarray]:
    """A camera message -> (stamp, HxWx3 uint8 RGB). A JPEG is decoded at the smallest of
    1/1, 1/2, 1/4, 1/8 scale whose short side is still >= `min_side` (0: full scale)."""
    if encoding == RAW_IMAGE:
        msg = _parse(RawImage, payload, MAX_IMAGE_BYTES)
        if msg.encoding not in ("rgb8", "bgr8"):
            raise DecodeError(f"RawImage encoding {msg.encoding!r}: expected 'rgb8' or 'bgr8'")
        w, h = msg.width, msg.height
        if not (0 < w <= MAX_IMAGE_SIDE and 0 < h <= MAX_IMAGE_SIDE) or msg.step < 3 * w:
            raise DecodeError(f"RawImage of {w}x{h}, step {msg.step}: expected 1..{MAX_IMAGE_SIDE} pixels a side "
                              "and step >= 3 * width")
        data = msg.data  # each access to a bytes field copies it
        if len(data) != msg.step * h:
            raise DecodeError(f"RawImage {w}x{h} step {msg.step}: {len(data)} data bytes, expected {msg.step * h}")
        image = np.frombuffer(data, np.uint8).reshape(h, msg.step)[:, :3 * w].reshape(h, w, 3)
        return _stamp(msg), image[..., ::-1] if msg.encoding == "bgr8" else image
    if encoding == COMPRESSED_IMAGE:
        msg = _parse(CompressedImage, payload, MAX_IMAGE_BYTES)
        if msg.format.lower() not in ("jpeg", "jpg"):
            raise DecodeError(f"CompressedImage format {msg.format!r}: expected 'jpeg'")
        data = msg.data
        h, w = jpeg_size(data)
        factor = 1
        while factor < 8 and min(h, w) // (2 * factor) >= min_side > 0:
            factor *= 2
        flags = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
                 8: cv2.IMREAD_REDUCED_COLOR_8}[factor]
        bgr = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
        if bgr is None:
            raise DecodeError(f"CompressedImage: {len(data)} bytes of JPEG did not decode")
        return _stamp(msg), cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    raise DecodeError(f"camera encoding {encoding!r}: expected {RAW_IMAGE!r} or {COMPRESSED_IMAGE!r}")


def jpeg_size(data: bytes) -> tuple[int, int]:
    """(height, width) from a JPEG's start-of-frame marker, without decoding it."""
    if data[:2] != b"\xff\xd8":
        raise DecodeError("CompressedImage: data does not start with a JPEG marker")
    i = 2
    while i + 9 <= len(data):
        if data[i] != 0xFF:
            raise DecodeError(f"CompressedImage: corrupt JPEG marker at byte {i}")
        marker = data[i + 1]
        if marker == 0xFF:
            i += 1
            continue
        length = int.from_bytes(data[i + 2:i + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            return int.from_bytes(data[i + 5:i + 7], "big"), int.from_bytes(data[i + 7:i + 9], "big")
        i += 2 + length
    raise DecodeError("CompressedImage: JPEG without a frame header (truncated?)")


def _check_rgb(image: np.ndarray) -> None:
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image of shape {getattr(image, 'shape', None)}, dtype {getattr(image, 'dtype', None)}: "
                         "expected HxWx3 uint8")


# ---- point cloud ------------------------------------------------------------------------------

def encode_pointcloud(stamp: int, points: np.ndarray) -> bytes:
    """(N, 4) float32 [x, y, z, intensity] ego frame -> PointCloud."""
    points = np.ascontiguousarray(points, dtype=np.float32)
    if points.ndim != 2 or points.shape[1] != 4:
        raise ValueError(f"points of shape {points.shape}: expected (N, 4)")
    msg = PointCloud(frame_id=EGO_FRAME, point_stride=16, data=points.tobytes())
    msg.pose.orientation.w = 1.0
    msg.fields.extend(PackedElementField(name=n, offset=4 * i, type=FLOAT32) for i, n in enumerate(POINT_FIELDS))
    _set_stamp(msg, stamp)
    return msg.SerializeToString()


def decode_pointcloud(payload: bytes) -> tuple[int, np.ndarray]:
    """PointCloud -> (stamp, (N, 4) float32). The fields must be x, y, z, intensity float32."""
    msg = _parse(PointCloud, payload, MAX_CLOUD_BYTES)
    fields = [(f.name, f.offset, f.type) for f in msg.fields]
    expected = [(n, 4 * i, FLOAT32) for i, n in enumerate(POINT_FIELDS)]
    if fields != expected or msg.point_stride != 16:
        raise DecodeError(f"PointCloud fields {fields} stride {msg.point_stride}: expected {expected} stride 16")
    data = msg.data
    if len(data) % 16:
        raise DecodeError(f"PointCloud: {len(data)} data bytes is not a whole number of 16-byte points")
    if msg.frame_id != EGO_FRAME:
        raise DecodeError(f"PointCloud frame_id {msg.frame_id!r}: expected {EGO_FRAME!r}")
    return _stamp(msg), np.frombuffer(data, np.float32).reshape(-1, 4)


# ---- attention ---------------------------------------------------------------------------------

def encode_attention(stamp: int, attention: np.ndarray) -> bytes:
    """(h, w) float32 in [0, 1] over the front crop -> RawImage '32FC1'."""
    attention = np.ascontiguousarray(attention, dtype=np.float32)
    if attention.ndim != 2:
        raise ValueError(f"attention of shape {attention.shape}: expected (h, w)")
    msg = RawImage(frame_id="front", width=attention.shape[1], height=attention.shape[0], encoding="32FC1",
                   step=attention.shape[1] * 4, data=attention.tobytes())
    _set_stamp(msg, stamp)
    return msg.SerializeToString()


def decode_attention(payload: bytes) -> tuple[int, np.ndarray]:
    msg = _parse(RawImage, payload, MAX_IMAGE_BYTES)
    w, h = msg.width, msg.height
    data = msg.data
    if msg.encoding != "32FC1" or msg.step != 4 * w or len(data) != 4 * w * h or not (w and h):
        raise DecodeError(f"attention RawImage {msg.encoding!r} {w}x{h} step {msg.step}, {len(data)} bytes: "
                          "expected '32FC1' with step 4 * width")
    return _stamp(msg), np.frombuffer(data, np.float32).reshape(h, w)


# ---- objects ------------------------------------------------------------------------------------

@dataclass
class Agents:
    """Perception of one frame, ego frame. detections (N, 7) [x, y, yaw, length, width,
    speed, score]; track_ids (M,); tracks (M, 5) [x, y, yaw, length, width]; velocity
    (M, 2) m/s; predicted (M, H, 2) future centres; missed (M,) s since last detected."""

    stamp: int
    detections: np.ndarray
    track_ids: np.ndarray
    tracks: np.ndarray
    velocity: np.ndarray
    predicted: np.ndarray
    missed: np.ndarray


AGENT_HEIGHT = 1.5  # m: boxes are drawn this tall
EGO_BOX = (0.0, 0.0, 0.0, 4.5, 2.0)  # x, y, yaw, length, width


def encode_objects(agents: Agents) -> bytes:
    """Agents -> SceneUpdate: entity 'ego' (the ego's box; it carries the stamp when nothing
    is seen), 'detection/<i>' (cube; metadata score, speed) and 'track/<id>' (cube, a line
    through the predicted centres; metadata vx, vy, missed)."""
    msg = SceneUpdate()
    add_box_entity(msg, agents.stamp, "ego", EGO_BOX, (0.2, 0.8, 0.2, 0.8))
    for i, (x, y, yaw, length, width, speed, score) in enumerate(np.asarray(agents.detections, float)):
        entity = add_box_entity(msg, agents.stamp, f"detection/{i}", (x, y, yaw, length, width),
                                (1.0, 0.6, 0.0, 0.5))
        entity.metadata.add(key="score", value=repr(float(score)))
        entity.metadata.add(key="speed", value=repr(float(speed)))
    for tid, box, vel, pred, missed in zip(agents.track_ids, np.asarray(agents.tracks, float),
                                           np.asarray(agents.velocity, float), np.asarray(agents.predicted, float),
                                           np.asarray(agents.missed, float)):
        entity = add_box_entity(msg, agents.stamp, f"track/{int(tid)}", box, (0.1, 0.5, 1.0, 0.7))
        for key, value in (("vx", vel[0]), ("vy", vel[1]), ("missed", missed)):
            entity.metadata.add(key=key, value=repr(float(value)))
        line = entity.lines.add(type=LinePrimitive.Type.Value("LINE_STRIP"), thickness=0.1)
        line.pose.orientation.w = 1.0
        line.color.b, line.color.a = 1.0, 1.0
        for px, py in [box[:2], *pred]:
            line.points.add(x=float(px), y=float(py), z=0.2)
    return msg.SerializeToString()


def add_box_entity(msg: SceneUpdate, stamp: int, entity_id: str, box, rgba, frame_id: str = EGO_FRAME):
    """Append an entity with one cube: box [x, y, yaw, length, width] in `frame_id`."""
    x, y, yaw, length, width = map(float, box)
    entity = msg.entities.add(frame_id=frame_id, id=entity_id, frame_locked=True)
    _set_stamp(entity, stamp)
    cube = entity.cubes.add(size={"x": length, "y": width, "z": AGENT_HEIGHT})
    cube.pose.position.x, cube.pose.position.y, cube.pose.position.z = x, y, AGENT_HEIGHT / 2
    cube.pose.orientation.z, cube.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    cube.color.r, cube.color.g, cube.color.b, cube.color.a = rgba
    return entity


def decode_objects(payload: bytes) -> Agents:
    """SceneUpdate written by encode_objects -> Agents."""
    msg = _parse(SceneUpdate, payload, MAX_SCENE_BYTES)
    stamps = {_stamp(e) for e in msg.entities}
    if len(stamps) != 1 or sum(e.id == "ego" for e in msg.entities) != 1:
        raise DecodeError(f"SceneUpdate with stamps {sorted(stamps)} and {len(msg.entities)} entities: expected "
                          "one stamp and one 'ego' entity")
    detections, ids, tracks, velocity, predicted, missed = [], [], [], [], [], []
    for e in msg.entities:
        if e.id == "ego":
            continue
        kind, _, index = e.id.partition("/")
        if kind not in ("detection", "track") or not index.lstrip("-").isdigit() or len(e.cubes) != 1:
            raise DecodeError(f"SceneUpdate entity {e.id!r} with {len(e.cubes)} cubes: expected "
                              "'detection/<i>' or 'track/<id>' with one cube")
        box = cube_box(e.cubes[0])
        meta = _metadata(e, ("score", "speed") if kind == "detection" else ("vx", "vy", "missed"))
        if kind == "detection":
            detections.append([*box, meta["speed"], meta["score"]])
        else:
            if not e.lines:
                raise DecodeError(f"SceneUpdate entity {e.id!r}: no line of predicted centres")
            ids.append(int(index))
            tracks.append(box)
            velocity.append([meta["vx"], meta["vy"]])
            missed.append(meta["missed"])
            predicted.append([[p.x, p.y] for p in e.lines[0].points[1:]])
    horizons = {len(p) for p in predicted}
    if len(horizons) > 1:
        raise DecodeError(f"SceneUpdate: tracks with different prediction horizons {sorted(horizons)}")
    h = horizons.pop() if horizons else 0
    return Agents(stamps.pop(), np.array(detections, np.float32).reshape(-1, 7),
                  np.array(ids, np.int64), np.array(tracks, np.float32).reshape(-1, 5),
                  np.array(velocity, np.float32).reshape(-1, 2),
                  np.array(predicted, np.float32).reshape(len(ids), h, 2),
                  np.array(missed, np.float32))


def cube_box(cube) -> list[float]:
    """A SceneUpdate CubePrimitive -> [x, y (m), yaw (rad, in [-pi, pi)), length, width (m)]."""
    q = cube.pose.orientation
    yaw = 2 * math.atan2(q.z, q.w)
    yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
    return [cube.pose.position.x, cube.pose.position.y, yaw, cube.size.x, cube.size.y]


def _metadata(entity, keys: tuple[str, ...]) -> dict[str, float]:
    values = {kv.key: kv.value for kv in entity.metadata}
    try:
        out = {k: float(values[k]) for k in keys}
    except (KeyError, ValueError):
        raise DecodeError(f"SceneUpdate entity {entity.id!r} metadata {values}: expected numbers {keys}") from None
    if not all(map(math.isfinite, out.values())):
        raise DecodeError(f"SceneUpdate entity {entity.id!r} metadata {values}: non-finite value")
    return out
