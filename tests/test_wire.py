"""The wire contract: keys, JSON messages against their schemas, foxglove protobuf codecs."""

import json
import math

import cv2
import numpy as np
import pytest

from client import foxglove
from client.errors import DecodeError, KeyExprError
from client.keys import OUTPUT_TOPICS, SENSOR_TOPICS, Keys
from client.messages import JSON_MESSAGES, MAX_JSON_BYTES, Control, Plan, State, Traffic


def test_keys_build_and_parse_every_topic():
    keys = Keys("m2da")
    for topic in SENSOR_TOPICS + OUTPUT_TOPICS:
        key = keys.vehicle("car-7", topic)
        assert keys.parse(key) == ("car-7", topic)
    assert keys.service("gpu1") == "m2da/@service/gpu1"
    assert keys.info("gpu1") == "m2da/@service/gpu1/info"
    assert keys.info() == "m2da/@service/*/info"


@pytest.mark.parametrize("vid", ["", "a/b", "*", "car**", "x?", "@service", "a b", "v" * 65, 7])
def test_keys_refuse_bad_vehicle_ids(vid):
    with pytest.raises(KeyExprError, match="vehicle id"):
        Keys().vehicle(vid, "state")


def test_keys_refuse_other_namespaces_and_topics():
    keys = Keys("m2da")
    with pytest.raises(KeyExprError, match="namespace"):
        keys.parse("other/ego/state")
    with pytest.raises(KeyExprError, match="topic"):
        keys.parse("m2da/ego/sensor/radar")
    with pytest.raises(KeyExprError, match="namespace"):
        Keys("m2da/*")


MESSAGES = [
    State(5, [1.0, -2.0, 0.3], 4.2, [12.0, 1.5], "left"),
    Plan(5, [[1.0, 0.0], [2.0, 0.1]], 0.5),
    Control(5, -0.2, 0.4, 0.0, "cruise", 3.5, ["plan", "traffic"], {"forward_ms": 60.0}),
    Control.brake_for(6, "stale_input"),
    Traffic(5, 0.9, 0.01, 0.5),
]


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: type(m).__name__)
def test_json_messages_round_trip_and_name_their_schema(message):
    cls = type(message)
    assert cls.decode(message.encode()) == message
    assert cls.encoding() == f"application/json;m2da.{cls.__name__}"
    assert JSON_MESSAGES[f"m2da.{cls.__name__}"] is cls
    json.dumps(cls.SCHEMA)  # the schema is publishable JSON


@pytest.mark.parametrize("payload, match", [
    (b"\xff\xfe", "not JSON"),
    (b'{"stamp": 1, "steer": 0', "not JSON"),
    (b"[1, 2]", "expected object"),
    (b'{"stamp": 1, "steer": 0, "throttle": 0, "brake": 0}', r"missing \['reason'\]"),
    (b'{"stamp": 1, "steer": 2, "throttle": 0, "brake": 0, "reason": "cruise"}', "above the maximum"),
    (b'{"stamp": 1, "steer": 0, "throttle": 0, "brake": 0, "reason": "nap"}', "expected one of"),
    (b'{"stamp": 1, "steer": NaN, "throttle": 0, "brake": 0, "reason": "cruise"}', "finite"),
    (b'{"stamp": -1, "steer": 0, "throttle": 0, "brake": 0, "reason": "cruise"}', "below the minimum"),
    (b'{"stamp": 1.5, "steer": 0, "throttle": 0, "brake": 0, "reason": "cruise"}', "integer"),
    (b'{"stamp": 1, "steer": 0, "throttle": 0, "brake": 0, "reason": "cruise", "x": 1}', r"unknown fields \['x'\]"),
    (b'{"stamp": 1, "steer": true, "throttle": 0, "brake": 0, "reason": "cruise"}', "expected a number"),
    (b'{"stamp": 1, "steer": 0, "throttle": 0, "brake": 0, "reason": "cruise", "timings_ms": {"a": "b"}}',
     "timings_ms.a"),
])
def test_json_decoding_is_strict_and_says_what_is_wrong(payload, match):
    with pytest.raises(DecodeError, match=match):
        Control.decode(payload)


def test_json_oversized_payload_is_refused_before_parsing():
    with pytest.raises(DecodeError, match="exceeds"):
        State.decode(b" " * (MAX_JSON_BYTES + 1))


def test_state_checks_pose_and_target_shapes():
    with pytest.raises(DecodeError, match=r"pose: 2 items"):
        State.decode(b'{"stamp": 1, "pose": [0, 0], "speed": 1, "target_point": [1, 0]}')
    with pytest.raises(DecodeError, match=r"target_point\[1\]"):
        State.decode(b'{"stamp": 1, "pose": [0, 0, 0], "speed": 1, "target_point": [1, "a"]}')


@pytest.fixture
def image():
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (15, 20, 3), dtype=np.uint8)
    return cv2.resize(base, (800, 600), interpolation=cv2.INTER_CUBIC)  # smooth, as camera images are


def test_raw_image_round_trip(image):
    payload = foxglove.encode_raw_image(123_456_789_012, image, "front")
    stamp, out = foxglove.decode_image(foxglove.RAW_IMAGE, payload)
    assert stamp == 123_456_789_012
    np.testing.assert_array_equal(out, image)


def test_bgr_raw_image_comes_back_rgb(image):
    msg = foxglove.RawImage(width=800, height=600, encoding="bgr8", step=2400, data=image[..., ::-1].tobytes())
    _, out = foxglove.decode_image(foxglove.RAW_IMAGE, msg.SerializeToString())
    np.testing.assert_array_equal(out, image)


def test_jpeg_round_trip_and_reduced_decoding(image):
    payload = foxglove.encode_jpeg_image(7, image, "front", quality=95)
    assert len(payload) < image.nbytes / 4
    stamp, full = foxglove.decode_image(foxglove.COMPRESSED_IMAGE, payload)
    assert stamp == 7 and full.shape == image.shape
    assert np.abs(full.astype(int) - image).mean() < 4
    _, half = foxglove.decode_image(foxglove.COMPRESSED_IMAGE, payload, min_side=256)
    assert half.shape == (300, 400, 3)  # 1/2 keeps the short side >= 256; 1/4 would not
    _, eighth = foxglove.decode_image(foxglove.COMPRESSED_IMAGE, payload, min_side=64)
    assert eighth.shape == (75, 100, 3)
    assert foxglove.jpeg_size(foxglove.CompressedImage.FromString(payload).data) == (600, 800)


def test_pointcloud_round_trip():
    points = np.random.default_rng(1).normal(0, 10, (3000, 4)).astype(np.float32)
    stamp, out = foxglove.decode_pointcloud(foxglove.encode_pointcloud(99, points))
    assert stamp == 99
    np.testing.assert_array_equal(out, points)


def test_attention_round_trip():
    att = np.random.default_rng(2).random((64, 64)).astype(np.float32)
    stamp, out = foxglove.decode_attention(foxglove.encode_attention(3, att))
    assert stamp == 3
    np.testing.assert_array_equal(out, att)


def test_objects_round_trip_with_detections_and_tracks():
    agents = foxglove.Agents(
        stamp=42, detections=np.array([[5.0, 1.0, 0.3, 4.5, 2.0, 3.0, 0.9], [9.0, -2.0, -3.0, 0.8, 0.8, 1.2, 0.6]],
                                      np.float32),
        track_ids=np.array([3, 8]), tracks=np.array([[5.1, 1.1, 0.3, 4.4, 1.9], [12.0, 0.0, 3.1, 4.0, 2.0]],
                                                    np.float32),
        velocity=np.array([[1.0, 0.1], [-2.0, 0.0]], np.float32),
        predicted=np.random.default_rng(3).normal(0, 5, (2, 4, 2)).astype(np.float32),
        missed=np.array([0.0, 0.5], np.float32))
    out = foxglove.decode_objects(foxglove.encode_objects(agents))
    assert out.stamp == 42
    for field in ("detections", "tracks", "velocity", "predicted", "missed"):
        np.testing.assert_allclose(getattr(out, field), getattr(agents, field), atol=1e-5, err_msg=field)
    np.testing.assert_array_equal(out.track_ids, agents.track_ids)


def test_empty_objects_keep_their_stamp():
    empty = foxglove.Agents(11, np.zeros((0, 7)), np.zeros(0, int), np.zeros((0, 5)), np.zeros((0, 2)),
                            np.zeros((0, 3, 2)), np.zeros(0))
    out = foxglove.decode_objects(foxglove.encode_objects(empty))
    assert out.stamp == 11 and out.detections.shape == (0, 7) and out.predicted.shape[0] == 0


def test_objects_decode_with_the_standard_foxglove_schema():
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    agents = foxglove.Agents(1, np.array([[5, 1, 0, 4, 2, 3, 0.9]], np.float32), np.zeros(0, int),
                             np.zeros((0, 5)), np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0))
    msg = SceneUpdate.FromString(foxglove.encode_objects(agents))
    assert [e.id for e in msg.entities] == ["ego", "detection/0"]
    assert math.isclose(msg.entities[1].cubes[0].size.x, 4.0)


def _raw(**fields):
    base = dict(width=4, height=2, encoding="rgb8", step=12, data=bytes(24))
    base.update(fields)
    return foxglove.RawImage(**base).SerializeToString()


@pytest.mark.parametrize("encoding, payload, match", [
    (foxglove.RAW_IMAGE, b"\x0a\xff\xff\xff", "malformed or truncated"),
    (foxglove.RAW_IMAGE, _raw(data=bytes(23)), "23 data bytes, expected 24"),
    (foxglove.RAW_IMAGE, _raw(encoding="mono16"), "encoding 'mono16'"),
    (foxglove.RAW_IMAGE, _raw(width=0, data=b""), "0x2"),
    (foxglove.RAW_IMAGE, _raw(width=100000, step=300000, data=b""), "pixels a side"),
    (foxglove.COMPRESSED_IMAGE, foxglove.CompressedImage(format="png", data=b"x").SerializeToString(), "'png'"),
    (foxglove.COMPRESSED_IMAGE, foxglove.CompressedImage(format="jpeg", data=b"nope").SerializeToString(),
     "JPEG marker"),
    ("application/json;m2da.State", b"{}", "camera encoding"),
])
def test_bad_images_are_refused_with_the_reason(encoding, payload, match):
    with pytest.raises(DecodeError, match=match):
        foxglove.decode_image(encoding, payload)


def test_truncated_jpeg_is_refused(image):
    data = foxglove.CompressedImage.FromString(foxglove.encode_jpeg_image(1, image, "front")).data
    for cut in (4, 200):
        payload = foxglove.CompressedImage(format="jpeg", data=data[:cut]).SerializeToString()
        with pytest.raises(DecodeError):
            foxglove.decode_image(foxglove.COMPRESSED_IMAGE, payload)


def test_truncated_protobuf_of_every_sensor_is_refused(image):
    payloads = {
        "image": (lambda p: foxglove.decode_image(foxglove.RAW_IMAGE, p), foxglove.encode_raw_image(1, image, "f")),
        "cloud": (foxglove.decode_pointcloud, foxglove.encode_pointcloud(1, np.ones((100, 4), np.float32))),
        "attention": (foxglove.decode_attention, foxglove.encode_attention(1, np.ones((8, 8), np.float32))),
    }
    for name, (decode, payload) in payloads.items():
        with pytest.raises(DecodeError, match="malformed or truncated"):
            decode(payload[: len(payload) // 2])
            pytest.fail(f"a truncated {name} decoded")


def test_pointcloud_with_other_fields_or_ragged_data_is_refused():
    msg = foxglove.PointCloud.FromString(foxglove.encode_pointcloud(1, np.ones((10, 4), np.float32)))
    msg.data = msg.data[:-3]
    with pytest.raises(DecodeError, match="whole number"):
        foxglove.decode_pointcloud(msg.SerializeToString())
    msg = foxglove.PointCloud.FromString(foxglove.encode_pointcloud(1, np.ones((10, 4), np.float32)))
    msg.fields[3].name = "ring"
    with pytest.raises(DecodeError, match="fields"):
        foxglove.decode_pointcloud(msg.SerializeToString())


def test_oversized_protobuf_is_refused_before_parsing(monkeypatch):
    monkeypatch.setattr(foxglove, "MAX_CLOUD_BYTES", 1000)
    with pytest.raises(DecodeError, match="exceeds the limit"):
        foxglove.decode_pointcloud(foxglove.encode_pointcloud(1, np.ones((100, 4), np.float32)))


def test_objects_of_unknown_shape_are_refused():
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    msg = SceneUpdate()
    msg.entities.add(id="ego").cubes.add()
    msg.entities.add(id="banana/1").cubes.add()
    with pytest.raises(DecodeError, match="banana"):
        foxglove.decode_objects(msg.SerializeToString())
    with pytest.raises(DecodeError, match="one 'ego' entity"):
        foxglove.decode_objects(SceneUpdate().SerializeToString())
