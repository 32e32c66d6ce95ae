"""`m2da-mcap`: look into, render, replay and repair drive recordings.

    m2da-mcap info FILE.mcap                      # topics, counts, duration, route, scores
    m2da-mcap render FILE.mcap --at 12.5 --out frame.png   [--video drive.mp4]
    m2da-mcap replay FILE.mcap --connect tcp/127.0.0.1:7447  # through a running service; compare
    m2da-mcap recover CRASHED.mcap --out FIXED.mcap
    m2da-mcap paths A.mcap B.mcap --label A --label B --out paths.png   # driven paths on the route
    m2da-mcap lights A.mcap [B.mcap ...] --threshold 0.35 --out lights.png  # red light output at lights
    m2da-mcap redlights A.mcap [B.mcap ...]   # red lights under the scorer's rule now, the score so
    m2da-mcap timeline FILE.mcap --from 90 --to 130 --every 0.5   # step by step: pose, reason, outputs
    m2da-mcap controller FILE.mcap --set controller.nudge_after=10 --from 90   # the controller again, offline
    m2da-mcap clearance FILE.mcap --below 0.5     # close passes: how near the car came to each actor
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import sys
from collections import Counter, defaultdict, deque
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from client.messages import Control, Plan

SENSOR_SUFFIXES = ("/sensor/camera/left", "/sensor/camera/front", "/sensor/camera/right", "/sensor/lidar", "/state")


class RecordingError(ValueError):
    """A recording cannot be read or lacks what was asked for; the message says which."""


def scan(path: str | Path):
    """Every record of a file, in file order, also from a file whose writer crashed: yields
    Schema, Channel, Message and Metadata records and stops at a truncated tail. Returns,
    as the generator's value, the error that ended it early (None for a whole file)."""
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"recording {str(path)!r}: {exc.strerror}") from None
    with f:
        try:
            for record in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                if isinstance(record, (Schema, Channel, Message, Metadata)):
                    yield record
        except (McapError, EOFError, ValueError, OSError) as exc:  # the tail a crash cut off
            return exc
    return None


class Drive:
    """A recording in memory, messages grouped by topic: {topic: [(log_time, data)]} plus
    channels' schemas and the metadata; `truncated` says why reading stopped early.
    keep: the topics whose messages are kept (all if None; one starting with '/' keeps every
    topic ending in it, as '/traffic' does 'm2da/ego/traffic'); the others are only counted
    (`counts`, and `span`, the first and last log time of all): a whole `long10` route
    records 2.6-3.6 GB, more than this machine's memory.
    until: a log time (ns); if given, each kept topic keeps only its newest message at or
    before it (or, lacking one, its first), which is all one frame needs (`render --at`)."""

    def __init__(self, path: str | Path, keep: Iterable[str] | None = None, until: int | None = None):
        self.path = Path(path)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.messages: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
        self.counts: Counter[str] = Counter()
        self.span: tuple[int, int] | None = None
        self.metadata: dict[str, dict[str, str]] = {}
        kept = None if keep is None else tuple(keep)
        suffixes = tuple(k for k in kept or () if k.startswith("/"))  # kept topics that end so
        self._times: dict[str, list[int]] = {}  # topic -> sorted log times, made on first lookup
        records = scan(path)
        while True:
            try:
                record = next(records)
            except StopIteration as stop:
                self.truncated = stop.value
                break
            if isinstance(record, Schema):
                self.schemas[record.id] = record
            elif isinstance(record, Channel):
                self.channels[record.id] = record
            elif isinstance(record, Metadata):
                self.metadata[record.name] = dict(record.metadata)
            elif record.channel_id in self.channels:
                topic = self.channels[record.channel_id].topic
                self.counts[topic] += 1
                first, last = self.span or (record.log_time, record.log_time)
                self.span = (min(first, record.log_time), max(last, record.log_time))
                if not (kept is None or topic in kept or topic.endswith(suffixes)):
                    continue
                if until is None:
                    self.messages[topic].append((record.log_time, record.data))
                elif not self.messages[topic] or _nearer(record.log_time, self.messages[topic][0][0], until):
                    self.messages[topic] = [(record.log_time, record.data)]
        if not self.channels:
            raise RecordingError(f"recording {str(path)!r} holds no channels (not an MCAP file, or empty)")

    def topic(self, suffix: str) -> str | None:
        """The topic ending in `suffix` (the vehicle's keys carry namespace and id)."""
        return _ending_in(self.messages, suffix)

    def at(self, suffix: str, stamp: int) -> bytes | None:
        """The message of a topic with the newest log time <= stamp."""
        topic = self.topic(suffix)
        if topic is None:
            return None
        if topic not in self._times:
            self.messages[topic].sort(key=lambda m: m[0])
            self._times[topic] = [t for t, _ in self.messages[topic]]
        i = bisect.bisect_right(self._times[topic], stamp)
        return self.messages[topic][i - 1][1] if i else None

    def ego_poses(self) -> list[tuple[int, bytes]]:
        """The true ego poses (`truth/ego_pose` FrameTransforms) [(log_time, data)], in time
        order; RecordingError if the recording has none (not a simulator drive)."""
        poses = sorted(self.messages.get("truth/ego_pose", []), key=lambda m: m[0])
        if not poses:
            raise RecordingError(f"recording {str(self.path)!r} has no truth/ego_pose: not a simulator drive")
        return poses

    def stamps(self) -> list[int]:
        topic = self.topic("state")
        return sorted(t for t, _ in self.messages.get(topic, []))

    def last_json(self, topic: str) -> dict | None:
        messages = self.messages.get(topic)
        return json.loads(messages[-1][1]) if messages else None


class DriveStream:
    """A recording read once, in file order, frame after frame, holding only the messages a
    frame still needs: for `render --video` and `replay` of a whole route (2-4 GB, more than
    this machine's memory as a Drive). `frames()` yields each frame's stamp (its `state`'s log
    time) once the file has gone `lag` ns past it, as one frame's outputs may be written
    after the next frame's sensors; then `at` answers as a Drive's would, and `exact` gives a
    topic's message of that very stamp. `metadata` and
    `last_json` (the route, the results written at the end) come from `small`, a Drive that
    holds those topics, read first (`render` passes the one it read for `--at`)."""

    def __init__(self, path: str | Path, small: Drive, lag: int = 1_000_000_000):
        self.path, self.small, self.lag = Path(path), small, lag
        self.metadata = small.metadata
        self.times: dict[str, list[int]] = defaultdict(list)  # topic -> sorted log times of what is held
        self.data: dict[str, list[bytes]] = defaultdict(list)

    def topic(self, suffix: str) -> str | None:
        return _ending_in(self.times, suffix)

    def at(self, suffix: str, stamp: int) -> bytes | None:
        topic = self.topic(suffix)
        if topic is None:
            return None
        i = bisect.bisect_right(self.times[topic], stamp)
        return self.data[topic][i - 1] if i else None

    def exact(self, suffix: str, stamp: int) -> bytes | None:
        """The held message of a topic logged at exactly `stamp`, if any."""
        topic = self.topic(suffix)
        if topic is None:
            return None
        i = bisect.bisect_left(self.times[topic], stamp)
        return self.data[topic][i] if i < len(self.times[topic]) and self.times[topic][i] == stamp else None

    def last_json(self, topic: str) -> dict | None:
        return self.small.last_json(topic)

    def frames(self) -> Iterator[int]:
        channels: dict[int, str] = {}
        pending: deque[int] = deque()  # stamps of frames read, not yet yielded
        records = scan(self.path)
        for record in records:
            if isinstance(record, Channel):
                channels[record.id] = record.topic
            if not isinstance(record, Message) or record.channel_id not in channels:
                continue
            topic = channels[record.channel_id]
            i = bisect.bisect_right(self.times[topic], record.log_time)
            self.times[topic].insert(i, record.log_time)
            self.data[topic].insert(i, record.data)
            if topic.endswith("/state"):
                bisect.insort(pending, record.log_time)
            while pending and record.log_time > pending[0] + self.lag:
                yield self._next(pending)
        while pending:
            yield self._next(pending)

    def _next(self, pending: deque[int]) -> int:
        """The oldest pending frame's stamp, having dropped what no frame from it on needs:
        of each topic, everything before its newest message at or before that stamp."""
        stamp = pending.popleft()
        for topic, times in self.times.items():
            keep = max(bisect.bisect_right(times, stamp) - 1, 0)
            del times[:keep], self.data[topic][:keep]
        return stamp


def _ending_in(topics: Iterable[str], suffix: str) -> str | None:
    """The topic ending in `suffix` (the vehicle's keys carry namespace and id)."""
    found = [t for t in topics if t == suffix or t.endswith("/" + suffix.lstrip("/"))]
    return found[0] if found else None


def _nearer(new: int, old: int, until: int) -> bool:
    """Whether log time `new` is a better frame for `until` than `old`: the newest at or
    before it, else the first after it."""
    if new <= until:
        return old > until or new >= old
    return old > until and new < old


# ---- info --------------------------------------------------------------------------------

INFO_TOPICS = ("truth/route", "results/route")  # what `info` reads of a drive; the rest it counts


def info(drive: Drive) -> dict:
    topics = {}
    for ch in drive.channels.values():
        schema = drive.schemas.get(ch.schema_id)
        topics[ch.topic] = {"count": drive.counts[ch.topic], "schema": schema.name if schema else "",
                            "encoding": ch.message_encoding}
    route = drive.last_json("truth/route")
    result = drive.last_json("results/route")
    out = {"path": str(drive.path), "bytes": drive.path.stat().st_size, "topics": topics,
           "duration_s": (drive.span[1] - drive.span[0]) / 1e9 if drive.span else 0.0, "metadata": drive.metadata,
           "route": {"route_id": route["route_id"], "length_m": route["length"]} if route else None,
           "result": result["record"] if result else None,
           "complete": drive.truncated is None}
    return out


def print_info(summary: dict) -> None:
    print(f"{summary['path']}: {summary['bytes'] / 1e6:.1f} MB, {summary['duration_s']:.1f} s"
          + ("" if summary["complete"] else "  (writer did not finish: run `m2da-mcap recover`)"))
    for name, values in summary["metadata"].items():
        print(f"  {name}: " + ", ".join(f"{k}={v}" for k, v in values.items() if k != "json"))
    if summary["route"]:
        print(f"  route {summary['route']['route_id']}, {summary['route']['length_m']:.0f} m")
    for topic, t in sorted(summary["topics"].items()):
        print(f"  {topic:<36}{t['count']:>7}  {t['schema']}")
    r = summary["result"]
    if r:
        s = r["scores"]
        print(f"  {r['status']}: DS {s['score_composed']:.1f}, RC {s['score_route']:.1f}, IS {s['score_penalty']:.3f}; "
              + ", ".join(f"{k} {len(v)}" for k, v in r["infractions"].items() if v))
        if "tracking" in r:
            print("  tracking vs truth: " + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                                                      for k, v in r["tracking"].items()))


# ---- replay ------------------------------------------------------------------------------

def replay(stream: DriveStream, client, timeout: float) -> dict:
    """Republish every recorded frame into the service (in order, one answer at a time) and
    compare its answers with the recorded ones, reading the file as it goes."""
    if not any(topic.endswith("/control") for topic in stream.small.counts):
        raise RecordingError(f"recording {str(stream.path)!r} has no service answers to compare with "
                             "(was it driven by the expert?)")
    stats = {"frames": 0, "compared": 0, "no_answer": 0, "max_waypoint_diff_m": 0.0, "max_steer_diff": 0.0,
             "max_throttle_diff": 0.0, "max_brake_diff": 0.0, "reason_mismatches": 0}
    for stamp in stream.frames():
        payloads = {suffix.lstrip("/"): stream.exact(suffix, stamp) for suffix in SENSOR_SUFFIXES}
        if any(p is None for p in payloads.values()):
            continue
        client.publish(payloads)
        stats["frames"] += 1
        answer = client.wait(stamp, timeout)
        if answer is None or answer.control is None:
            stats["no_answer"] += 1
            continue
        recorded = stream.exact("control", stamp)
        if recorded is None:
            continue
        stats["compared"] += 1
        old = Control.decode(recorded)
        for name in ("steer", "throttle", "brake"):
            key = f"max_{name}_diff"
            stats[key] = max(stats[key], abs(getattr(old, name) - getattr(answer.control, name)))
        stats["reason_mismatches"] += old.reason != answer.control.reason
        plan = stream.exact("plan", stamp)
        if plan is not None and answer.plan is not None:
            diff = np.abs(np.array(Plan.decode(plan).waypoints) - np.array(answer.plan.waypoints))
            stats["max_waypoint_diff_m"] = max(stats["max_waypoint_diff_m"], float(diff.max()))
    return stats


# ---- recover -----------------------------------------------------------------------------

def recover(path: str | Path, out: str | Path) -> dict:
    """Copy every readable record of a (crashed) file into a new, indexed file."""
    writer_file = open(out, "wb")
    writer = Writer(writer_file)
    writer.start(profile="", library="m2da-mcap recover")
    schema_ids, channel_ids, messages = {}, {}, 0
    records = scan(path)
    while True:
        try:
            record = next(records)
        except StopIteration as stop:
            error = stop.value
            break
        if isinstance(record, Schema) and record.id not in schema_ids:
            schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel) and record.id not in channel_ids:
            channel_ids[record.id] = writer.register_channel(record.topic, record.message_encoding,
                                                             schema_ids.get(record.schema_id, 0), dict(record.metadata))
        elif isinstance(record, Metadata):
            writer.add_metadata(record.name, dict(record.metadata))
        elif isinstance(record, Message) and record.channel_id in channel_ids:
            writer.add_message(channel_ids[record.channel_id], record.log_time, record.data, record.publish_time,
                               record.sequence)
            messages += 1
    writer.finish()
    writer_file.close()
    return {"messages": messages, "stopped_by": None if error is None else f"{type(error).__name__}: {error}"}


def check_indexed(path: str | Path) -> int:
    """The message count from a file's summary, read by the seeking reader (fails if unindexed)."""
    with open(path, "rb") as f:
        try:
            summary = make_reader(f).get_summary()
        except McapError as exc:
            raise RecordingError(f"recording {str(path)!r} is not readable by the seeking reader ({exc}); "
                                 "did its writer crash? `m2da-mcap recover` rebuilds it") from None
    if summary is None or summary.statistics is None:
        raise RecordingError(f"recording {str(path)!r} has no summary section")
    return summary.statistics.message_count


# ---- command line ------------------------------------------------------------------------

def _time_window(parser: argparse.ArgumentParser) -> None:
    """--from and --to: the simulated times (s) a command reads, as args.start and args.end."""
    parser.add_argument("--from", dest="start", type=float, default=0.0, metavar="SECONDS")
    parser.add_argument("--to", dest="end", type=float, default=math.inf, metavar="SECONDS")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="m2da-mcap", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_info = sub.add_parser("info", help="topics, counts, duration, route and scores")
    p_info.add_argument("file")
    p_info.add_argument("--json", action="store_true")
    p_render = sub.add_parser("render", help="one frame as a PNG (cameras, attention, BEV), or the drive as MP4")
    p_render.add_argument("file")
    p_render.add_argument("--at", type=float, default=0.0, metavar="SECONDS", help="simulation time of the frame")
    p_render.add_argument("--out", type=Path, default=Path("frame.png"))
    p_render.add_argument("--video", type=Path, metavar="MP4", help="also write every frame as a video")
    p_replay = sub.add_parser("replay", help="republish the sensors into a running service and compare")
    p_replay.add_argument("file")
    p_replay.add_argument("--namespace", default="m2da")
    p_replay.add_argument("--vehicle", default="replay", help="the vehicle id to replay as")
    p_replay.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for each answer")
    p_replay.add_argument("--tolerance", type=float, default=1e-4,
                          help="largest waypoint (m) and control difference accepted")
    p_recover = sub.add_parser("recover", help="rebuild a valid, indexed file from one whose writer crashed")
    p_recover.add_argument("file")
    p_recover.add_argument("--out", type=Path, required=True)
    p_paths = sub.add_parser("paths", help="the paths drives of one route took, over the route, as a PNG")
    p_paths.add_argument("files", nargs="+")
    p_paths.add_argument("--label", action="append", help="one per file, in order (default: the file names)")
    p_paths.add_argument("--out", type=Path, default=Path("paths.png"))
    p_lights = sub.add_parser("lights", help="the red light output against the lights' states and distances")
    p_lights.add_argument("files", nargs="+")
    p_lights.add_argument("--threshold", type=float, default=0.35, help="the controller's red light threshold")
    p_lights.add_argument("--out", type=Path, help="also plot it, as a PNG")
    p_lights.add_argument("--standing", action="store_true", help="only the frames in which the car stood")
    p_red = sub.add_parser("redlights", help="the drive's red lights under the scorer's rule now, and its score so")
    p_red.add_argument("files", nargs="+")
    p_red.add_argument("--results", type=Path, help="a results file holding the drive's route: rescore its record")
    p_red.add_argument("--out", type=Path, help="where to write the rescored results file (with --results)")
    p_timeline = sub.add_parser("timeline", help="the drive step by step: where the car was, what it did and why")
    p_timeline.add_argument("file")
    _time_window(p_timeline)
    p_timeline.add_argument("--every", type=float, default=0.5, metavar="SECONDS", help="a line every so many s")
    p_control = sub.add_parser("controller", help="step the controller again on the recorded answers and compare")
    p_control.add_argument("file")
    p_control.add_argument("--checkpoint", type=Path, help="the checkpoint that drove: step the config this code "
                           "runs it with, not the recorded one (which recordings before session 23 lack)")
    p_control.add_argument("--set", nargs="+", default=[], metavar="SECTION.FIELD=VALUE", dest="settings",
                           help="config changes to try, e.g. controller.nudge_after=10")
    _time_window(p_control)
    p_control.add_argument("--every", type=float, default=0.5, metavar="SECONDS", help="a line every so many s")
    p_clear = sub.add_parser("clearance", help="close passes: how near the car's body came to each actor's box")
    p_clear.add_argument("file")
    p_clear.add_argument("--below", type=float, default=0.5, metavar="M", help="a pass: an actor under so many m")
    _time_window(p_clear)
    from client.session import ZenohSettings

    ZenohSettings.add_arguments(p_replay)
    args = parser.parse_args(argv)
    try:
        if args.command == "recover":
            result = recover(args.file, args.out)
            print(f"{args.out}: {result['messages']} messages, {check_indexed(args.out)} indexed"
                  + (f"; reading stopped at a cut-off tail ({result['stopped_by']})" if result["stopped_by"] else ""))
            return 0
        if args.command == "paths":
            from .mcap_paths import PATH_TOPICS, paths_figure

            if args.label and len(args.label) != len(args.files):
                parser.error(f"{len(args.label)} --label for {len(args.files)} files: give one per file, or none")
            paths_figure([Drive(f, PATH_TOPICS) for f in args.files], args.label or [Path(f).name for f in args.files],
                         args.out)
            print(f"{args.out}: {len(args.files)} drive(s)")
            return 0
        if args.command == "lights":
            from m2da.controller import STANDING

            from .mcap_lights import LIGHT_TOPICS, light_frames, light_table, lights_figure

            frames = np.concatenate([light_frames(Drive(f, LIGHT_TOPICS)) for f in args.files])
            if args.standing:
                frames = frames[frames[:, 3] < STANDING]
            print("\n".join(light_table(frames, args.threshold)))
            if args.out:
                names = [Path(f).name for f in args.files]
                title = ", ".join(names) if len(names) <= 3 else f"{len(names)} drives: {', '.join(names[:2])}, ..."
                lights_figure(frames, args.threshold, title + (", standing" if args.standing else ""), args.out)
                print(f"{args.out}: {len(frames)} frames")
            return 0
        if args.command == "redlights":
            from .mcap_redlights import REDLIGHT_TOPICS, red_lights, redlight_lines, rescore_results

            if (args.results is None) != (args.out is None) or (args.results and len(args.files) != 1):
                raise RecordingError("--results and --out go together, with one drive")
            for f in args.files:
                drive = Drive(f, REDLIGHT_TOPICS)
                lights = red_lights(drive)
                print("\n".join(redlight_lines(f, lights)))
            if args.results:
                try:
                    results_file = json.loads(args.results.read_text())
                except (OSError, ValueError) as exc:
                    raise RecordingError(f"--results {str(args.results)!r}: {exc}") from None
                args.out.write_text(json.dumps(rescore_results(results_file, lights), indent=1))
                print(f"{args.out}: route {lights.route_id} rescored")
            return 0
        if args.command == "timeline":
            from .mcap_timeline import TIMELINE_TOPICS, timeline

            for line in timeline(Drive(args.file, TIMELINE_TOPICS), args.start, args.end, args.every):
                print(line)
            return 0
        if args.command == "controller":
            return run_controller(args)
        if args.command == "clearance":
            from .mcap_clearance import CLEARANCE_TOPICS, clearance_lines

            for line in clearance_lines(Drive(args.file, CLEARANCE_TOPICS), args.below, args.start, args.end):
                print(line)
            return 0
        until = int(args.at * 1e9) if args.command == "render" else None  # one frame needs a message a topic
        drive = Drive(args.file, INFO_TOPICS if args.command in ("info", "replay") else None, until)
        if args.command == "info":
            summary = info(drive)
            if args.json:
                print(json.dumps(summary, indent=1))
            else:
                print_info(summary)
            return 0
        if args.command == "render":
            from .mcap_render import render_at, render_video

            size = render_at(drive, args.at, args.out)
            print(f"{args.out}: {size[0]}x{size[1]}")
            if args.video:
                frames = render_video(DriveStream(args.file, drive), args.video)  # its route and results
                print(f"{args.video}: {frames} frames")
            return 0
        return run_replay(args, drive)
    except RecordingError as exc:
        print(f"m2da-mcap: {exc}", file=sys.stderr)
        return 2


def run_controller(args) -> int:
    """`m2da-mcap controller`: 1 where the controls differ from the recorded ones without
    --set (the controller no longer drives as it did), else 0."""
    from .mcap_controller import CONTROLLER_TOPICS, config_note, controller_lines, drive_config, replay_controller

    small = Drive(args.file, CONTROLLER_TOPICS)
    cfg = drive_config(small.metadata, args.checkpoint, args.settings)
    if note := config_note(small.metadata, args.checkpoint):
        print(f"m2da-mcap: {note}", file=sys.stderr)
    differs = 0

    def counted(steps):
        nonlocal differs
        for step in steps:
            differs += step.differs
            yield step

    steps = counted(replay_controller(DriveStream(args.file, small), cfg, args.end))
    for line in controller_lines(steps, args.start, args.every):
        print(line, flush=True)
    return 1 if differs and not args.settings else 0


def run_replay(args, drive: Drive) -> int:
    from client.client import M2DAClient
    from client.session import ZenohSettings

    with M2DAClient(args.vehicle, ZenohSettings.from_args(args).config(), args.namespace, block=True) as client:
        if not client.wait_for_service(30):
            print("m2da-mcap: no M2DA service answered", file=sys.stderr)
            return 3
        stats = replay(DriveStream(args.file, drive), client, args.timeout)
    print(json.dumps(stats, indent=1))
    worst = max(stats["max_waypoint_diff_m"], stats["max_steer_diff"], stats["max_throttle_diff"],
                stats["max_brake_diff"])
    if stats["compared"] == 0 or stats["no_answer"] or stats["reason_mismatches"] or worst > args.tolerance:
        print(f"m2da-mcap: the replay differs from the recording (largest difference {worst:.3g}, "
              f"tolerance {args.tolerance:g})", file=sys.stderr)
        return 1
    print(f"replay matches the recording: {stats['compared']} frames, largest difference {worst:.3g}")
    return 0


if __name__ == "__main__":
    # main of the package's module, not of __main__: the errors that its helpers raise are
    # sim_client.mcap_tool's RecordingError, which __main__'s own class would not catch
    from sim_client.mcap_tool import main as package_main

    sys.exit(package_main())
