"""Our JSON messages (state, plan, control, traffic) with their published JSON schemas.

Every message carries `stamp`: integer ns of the sensor frame it belongs to. Poses and
points are REP-103 (x forward, y left, yaw counter-clockwise), metres, radians, m/s.
Zenoh encoding: 'application/json;m2da.<Name>'. Decoding validates against the schema
and refuses anything else with a DecodeError that says what is wrong.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

from .errors import DecodeError
from .schema import validate

MAX_JSON_BYTES = 64 * 1024
COMMANDS = ("follow", "left", "right", "straight", "change_left", "change_right")
ANSWER_PARTS = ("plan", "traffic", "attention", "objects")  # what may come with a control
REASONS = ("cruise", "plan_stop", "red_light", "stop_sign", "obstacle", "emergency", "nudge", "stale_input",
           "bad_input")

STAMP = {"type": "integer", "minimum": 0, "maximum": 2**63 - 1}
_NUMBER = {"type": "number"}
_POINT = {"type": "array", "items": _NUMBER, "minItems": 2, "maxItems": 2}
_UNIT = {"type": "number", "minimum": 0.0, "maximum": 1.0}


def schema(name: str, properties: dict, optional: tuple[str, ...] = ()) -> dict:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "$id": f"m2da.{name}", "title": name,
            "type": "object", "properties": {"stamp": STAMP, **properties},
            "required": ["stamp", *(k for k in properties if k not in optional)], "additionalProperties": False}


class JsonMessage:
    """Shared codec of the JSON messages: `encode()` -> bytes, `decode(payload)` -> message."""

    SCHEMA: dict
    MAX_BYTES = MAX_JSON_BYTES

    @classmethod
    def encoding(cls) -> str:
        return f"application/json;{cls.SCHEMA['$id']}"

    def encode(self) -> bytes:
        return json.dumps(dataclasses.asdict(self), separators=(",", ":"), allow_nan=False).encode()

    @classmethod
    def decode(cls, payload: bytes):
        name = cls.SCHEMA["$id"]
        if len(payload) > cls.MAX_BYTES:
            raise DecodeError(f"{name}: payload of {len(payload)} bytes exceeds {cls.MAX_BYTES}")
        try:
            value = json.loads(bytes(payload))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DecodeError(f"{name}: not JSON ({exc})") from None
        validate(value, cls.SCHEMA, name)
        return cls(**value)


@dataclass
class State(JsonMessage):
    """Ego state at a sensor frame. pose [x, y, yaw] world m/rad; speed m/s; target_point
    [x, y] ego frame m; command: the route command (COMMANDS)."""

    stamp: int
    pose: list[float]
    speed: float
    target_point: list[float]
    command: str = "follow"

    SCHEMA = schema("State", {"pose": {"type": "array", "items": _NUMBER, "minItems": 3, "maxItems": 3},
                               "speed": {"type": "number", "minimum": -100.0, "maximum": 100.0},
                               "target_point": _POINT, "command": {"type": "string", "enum": list(COMMANDS)}},
                     optional=("command",))


@dataclass
class Plan(JsonMessage):
    """Planned waypoints (W, 2) in the ego frame of the answered frame, `dt` s apart."""

    stamp: int
    waypoints: list[list[float]]
    dt: float = 0.5

    SCHEMA = schema("Plan", {"waypoints": {"type": "array", "items": _POINT, "minItems": 1, "maxItems": 100},
                              "dt": {"type": "number", "minimum": 0.0}}, optional=("dt",))


@dataclass
class Control(JsonMessage):
    """steer [-1, 1] (+ left), throttle and brake [0, 1], and why (REASONS); target_speed
    m/s; parts: the other outputs the service published for this stamp (Zenoh does not
    order deliveries across keys, so a client knows from this when a frame's answer is
    complete); timings_ms: the service's time on this frame by stage."""

    stamp: int
    steer: float
    throttle: float
    brake: float
    reason: str
    target_speed: float = 0.0
    parts: list[str] = field(default_factory=list)
    timings_ms: dict[str, float] = field(default_factory=dict)

    SCHEMA = schema("Control", {"steer": {"type": "number", "minimum": -1.0, "maximum": 1.0},
                                 "throttle": _UNIT, "brake": _UNIT,
                                 "reason": {"type": "string", "enum": list(REASONS)},
                                 "target_speed": {"type": "number", "minimum": 0.0},
                                 "parts": {"type": "array", "maxItems": 4,
                                           "items": {"type": "string", "enum": list(ANSWER_PARTS)}},
                                 "timings_ms": {"type": "object", "additionalProperties": _NUMBER}},
                     optional=("target_speed", "parts", "timings_ms"))

    @classmethod
    def brake_for(cls, stamp: int, reason: str) -> Control:
        return cls(stamp, 0.0, 0.0, 1.0, reason)


@dataclass
class Traffic(JsonMessage):
    """Traffic-state probabilities: red_light, stop_sign, junction, each in [0, 1]."""

    stamp: int
    red_light: float
    stop_sign: float
    junction: float

    SCHEMA = schema("Traffic", {"red_light": _UNIT, "stop_sign": _UNIT, "junction": _UNIT})


JSON_MESSAGES = {cls.SCHEMA["$id"]: cls for cls in (State, Plan, Control, Traffic)}
