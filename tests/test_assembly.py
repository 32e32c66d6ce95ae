"""Frame assembly: complete, missing, late, superseded and restarted frames."""

import pytest

from client.keys import SENSOR_TOPICS
from service.assembly import RESTART_GAP_NS, FrameAssembler

MS = 1_000_000  # ns
DEADLINE = 0.1  # s


def add_frame(asm, vehicle, stamp, now, skip=()):
    done = False
    for topic in SENSOR_TOPICS:
        if topic not in skip:
            done = asm.add(vehicle, topic, stamp, f"{topic}@{stamp}", now)
    return done


def test_a_complete_frame_is_ready_with_all_its_parts():
    asm = FrameAssembler(DEADLINE)
    assert add_frame(asm, "a", 50 * MS, now=1.0)
    [frame] = asm.take(8)
    assert frame.vehicle == "a" and frame.stamp == 50 * MS
    assert frame.parts == {t: f"{t}@{50 * MS}" for t in SENSOR_TOPICS}
    assert asm.take(8) == []


def test_a_frame_missing_a_part_expires_after_the_deadline_and_is_owed_a_brake():
    asm = FrameAssembler(DEADLINE)
    assert not add_frame(asm, "a", 50 * MS, now=1.0, skip=("sensor/lidar",))
    assert asm.expire(1.05) == []
    assert asm.next_deadline() == pytest.approx(1.1)
    [stale] = asm.expire(1.1)
    assert stale.stamp == 50 * MS and stale.missing() == ["sensor/lidar"]
    assert asm.counters.stale == 1 and asm.next_deadline() is None


def test_a_late_part_after_its_frame_expired_is_only_counted():
    asm = FrameAssembler(DEADLINE)
    add_frame(asm, "a", 50 * MS, now=1.0, skip=("state",))
    asm.expire(1.2)
    assert not asm.add("a", "state", 50 * MS, "late", now=1.3)  # a new incomplete frame of a closed stamp
    assert asm.expire(1.5) == []
    assert asm.counters.late_parts == 1 and asm.counters.stale == 1


def test_a_frame_completing_after_a_newer_one_was_served_is_dropped():
    asm = FrameAssembler(DEADLINE)
    add_frame(asm, "a", 50 * MS, now=1.0, skip=("sensor/lidar",))
    add_frame(asm, "a", 100 * MS, now=1.05)
    [frame] = asm.take(8)
    assert frame.stamp == 100 * MS
    assert asm.counters.superseded == 1  # the incomplete older frame was dropped, not left to expire
    assert not asm.add("a", "sensor/lidar", 50 * MS, "late", now=1.06)
    assert asm.take(8) == [] and asm.expire(2.0) == []


def test_only_the_newest_complete_frame_is_served():
    asm = FrameAssembler(DEADLINE)
    for i in range(1, 5):  # the model is busy: four frames complete before it takes one
        add_frame(asm, "a", i * 50 * MS, now=1.0 + i * 0.05)
    [frame] = asm.take(8)
    assert frame.stamp == 200 * MS
    assert asm.counters.superseded == 3 and asm.counters.complete == 4


def test_a_restart_far_back_in_time_is_served():
    asm = FrameAssembler(DEADLINE)
    add_frame(asm, "a", 60_000 * MS, now=1.0)
    asm.take(8)
    assert add_frame(asm, "a", 0, now=1.1)  # a new route: the clock went back by a minute
    assert [f.stamp for f in asm.take(8)] == [0]
    add_frame(asm, "a", RESTART_GAP_NS, now=1.2)
    assert not add_frame(asm, "a", RESTART_GAP_NS - 10 * MS, now=1.3)  # just behind: late, not a restart


def test_vehicles_are_batched_oldest_first_and_limited():
    asm = FrameAssembler(DEADLINE)
    add_frame(asm, "b", 50 * MS, now=1.02)
    add_frame(asm, "a", 50 * MS, now=1.01)
    add_frame(asm, "c", 50 * MS, now=1.03)
    assert [f.vehicle for f in asm.take(2)] == ["a", "b"]
    assert [f.vehicle for f in asm.take(2)] == ["c"]


def test_duplicates_are_counted_and_the_newest_copy_kept():
    asm = FrameAssembler(DEADLINE)
    asm.add("a", "state", 5, "first", now=1.0)
    asm.add("a", "state", 5, "second", now=1.0)
    add_frame(asm, "a", 5, now=1.0, skip=("state",))
    [frame] = asm.take(1)
    assert frame.parts["state"] == "second" and asm.counters.duplicates == 1


def test_unknown_topics_are_refused():
    with pytest.raises(ValueError, match="topic='sensor/radar'"):
        FrameAssembler(DEADLINE).add("a", "sensor/radar", 1, None, now=0.0)
