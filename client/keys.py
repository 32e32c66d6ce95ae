"""Key expressions of DESIGN.md, built and parsed in one place.

    {ns}/{vid}/sensor/camera/{left,front,right}   vehicle -> service
    {ns}/{vid}/sensor/lidar                       vehicle -> service
    {ns}/{vid}/state                              vehicle -> service
    {ns}/{vid}/{plan,control,attention,objects,traffic}   service -> vehicle
    {ns}/@service/{sid}                           liveliness token
    {ns}/@service/{sid}/info                      queryable
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .errors import KeyExprError

CAMERAS = ("left", "front", "right")
SENSOR_TOPICS = tuple(f"sensor/camera/{c}" for c in CAMERAS) + ("sensor/lidar", "state")
OUTPUT_TOPICS = ("plan", "traffic", "attention", "objects", "control")  # control is published last
_NAME = re.compile(r"[A-Za-z0-9_\-.]{1,64}")


def check_name(value: str, what: str) -> str:
    """A namespace, vehicle or service id: 1-64 of [A-Za-z0-9_-.], no wildcard, slash or '@'."""
    if not isinstance(value, str) or not _NAME.fullmatch(value):
        raise KeyExprError(f"{what}={value!r}: expected 1-64 characters of letters, digits, '_', '-' or '.' "
                        "(no '/', '*', '$', '?', '#', '@' or spaces)")
    return value


@dataclass(frozen=True)
class Keys:
    """Every key of one namespace; vehicle keys take the vehicle id."""

    ns: str = "m2da"

    def __post_init__(self):
        check_name(self.ns, "namespace")

    def vehicle(self, vid: str, topic: str) -> str:
        check_name(vid, "vehicle id")
        if topic not in SENSOR_TOPICS and topic not in OUTPUT_TOPICS:
            raise KeyExprError(f"topic={topic!r}: expected one of {SENSOR_TOPICS + OUTPUT_TOPICS}")
        return f"{self.ns}/{vid}/{topic}"

    def all_vehicles(self, topic: str) -> str:
        """Wildcard over every vehicle's `topic` (e.g. 'sensor/**' or 'state')."""
        return f"{self.ns}/*/{topic}"

    def service(self, sid: str) -> str:
        return f"{self.ns}/@service/{check_name(sid, 'service id')}"

    def info(self, sid: str = "*") -> str:
        return f"{self.ns}/@service/{sid if sid == '*' else check_name(sid, 'service id')}/info"

    def services(self) -> str:
        return f"{self.ns}/@service/*"

    def parse(self, key: str) -> tuple[str, str]:
        """'{ns}/{vid}/{topic}' -> (vid, topic); anything else raises KeyExprError."""
        key = str(key)
        prefix = self.ns + "/"
        if not key.startswith(prefix):
            raise KeyExprError(f"key {key!r} is not in namespace {self.ns!r}")
        vid, _, topic = key[len(prefix):].partition("/")
        check_name(vid, "vehicle id")
        if topic not in SENSOR_TOPICS and topic not in OUTPUT_TOPICS:
            raise KeyExprError(f"key {key!r}: topic {topic!r} is not one of {SENSOR_TOPICS + OUTPUT_TOPICS}")
        return vid, topic
