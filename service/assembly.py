"""Frame assembly: group each vehicle's sensor parts by stamp; hand out only the newest
complete frame; expire frames whose parts do not all arrive within the deadline.

Per vehicle, a frame is *closed* when it is taken for inference or expires. A complete
frame supersedes every older one of that vehicle (they are dropped unanswered), so a
slow model never works through a queue of stale frames. An expiring frame newer than
everything closed is answered with a 'stale_input' brake; one older than that is a late
part of the past and is only counted. A complete frame with a stamp older than the last
closed one is a restart (the vehicle's clock went back) and is served.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from client.keys import SENSOR_TOPICS

MAX_PENDING = 8  # incomplete frames kept per vehicle
MAX_VEHICLES = 256
RESTART_GAP_NS = 1_000_000_000


@dataclass
class PendingFrame:
    """The parts of one frame received so far (topic -> decoded value); first: the
    monotonic time (s) its first part arrived; cost_ms: time spent on its parts as they
    arrived, by stage (summed over parts)."""

    vehicle: str
    stamp: int
    first: float
    parts: dict = field(default_factory=dict)
    cost_ms: dict = field(default_factory=dict)

    def missing(self, topics=SENSOR_TOPICS) -> list[str]:
        return [t for t in topics if t not in self.parts]


@dataclass
class AssemblyCounters:
    complete: int = 0
    superseded: int = 0
    stale: int = 0
    late_parts: int = 0
    duplicates: int = 0
    overflow: int = 0


class _VehicleFrames:
    def __init__(self):
        self.pending: dict[int, PendingFrame] = {}
        self.ready: PendingFrame | None = None
        self.closed: int | None = None  # newest stamp taken or expired


class FrameAssembler:
    """Not thread-safe; the service calls it under its lock. Times are monotonic seconds."""

    def __init__(self, deadline_s: float, topics: tuple[str, ...] = SENSOR_TOPICS):
        self.deadline_s = deadline_s
        self.topics = topics
        self.vehicles: dict[str, _VehicleFrames] = {}
        self.counters = AssemblyCounters()

    def add(self, vehicle: str, topic: str, stamp: int, value, now: float, cost_ms: dict | None = None) -> bool:
        """Store one part; True when it completed its frame."""
        if topic not in self.topics:
            raise ValueError(f"topic={topic!r}: expected one of {self.topics}")
        v = self.vehicles.get(vehicle)
        if v is None:
            if len(self.vehicles) >= MAX_VEHICLES:
                self.counters.overflow += 1
                return False
            v = self.vehicles[vehicle] = _VehicleFrames()
        frame = v.pending.get(stamp)
        if frame is None:
            if len(v.pending) >= MAX_PENDING:
                del v.pending[min(v.pending, key=lambda s: v.pending[s].first)]
                self.counters.overflow += 1
            frame = v.pending[stamp] = PendingFrame(vehicle, stamp, now)
        if topic in frame.parts:
            self.counters.duplicates += 1
        frame.parts[topic] = value
        for stage, ms in (cost_ms or {}).items():
            frame.cost_ms[stage] = frame.cost_ms.get(stage, 0.0) + ms
        if frame.missing(self.topics):
            return False
        del v.pending[stamp]
        frame.cost_ms["assemble_ms"] = (now - frame.first) * 1e3
        self.counters.complete += 1
        if v.closed is not None and v.closed - RESTART_GAP_NS < stamp <= v.closed:
            self.counters.late_parts += 1
            return False
        if v.ready is not None and 0 < v.ready.stamp - stamp < RESTART_GAP_NS:
            self.counters.superseded += 1  # a newer frame is already waiting
            return False
        restart = v.closed is not None and stamp <= v.closed
        older = [s for s in v.pending if s < stamp] if not restart else []
        for s in older:
            del v.pending[s]
        self.counters.superseded += len(older) + (v.ready is not None)
        v.ready = frame
        return True

    def take(self, limit: int) -> list[PendingFrame]:
        """Up to `limit` ready frames, one per vehicle, those waiting longest first."""
        ready = sorted((v.ready for v in self.vehicles.values() if v.ready is not None), key=lambda f: f.first)
        out = ready[:limit]
        for frame in out:
            v = self.vehicles[frame.vehicle]
            v.ready = None
            v.closed = frame.stamp
        return out

    def expire(self, now: float) -> list[PendingFrame]:
        """Frames past the deadline that are owed a 'stale_input' brake (late parts of the
        past are dropped and counted)."""
        stale = []
        for v in self.vehicles.values():
            for stamp in sorted(s for s, f in v.pending.items() if now - f.first >= self.deadline_s):
                frame = v.pending.pop(stamp)
                if v.closed is not None and v.closed - RESTART_GAP_NS < stamp <= v.closed:
                    self.counters.late_parts += 1
                    continue
                v.closed = stamp
                self.counters.stale += 1
                stale.append(frame)
        return stale

    def next_deadline(self) -> float | None:
        """Monotonic time of the earliest pending frame's deadline."""
        firsts = [f.first for v in self.vehicles.values() for f in v.pending.values()]
        return min(firsts) + self.deadline_s if firsts else None

    def has_ready(self) -> bool:
        return any(v.ready is not None for v in self.vehicles.values())

    def forget(self, vehicle: str) -> None:
        self.vehicles.pop(vehicle, None)
