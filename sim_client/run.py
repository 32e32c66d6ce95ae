"""Drive routes and score them: one episode per route spec, results in the leaderboard layout.

An agent gets the world (privileged agents read it) and, when it asks for them, the
sensors of each step, and answers steer / throttle / brake. `run_route` loops until the
scorer ends the route; `run_suite` does every route of a suite, repeated. An agent that
cannot go on raises `AgentFailed`: its route ends 'Failed - Agent crashed', scored on what
was driven, and the suite goes on with the next route (as the leaderboard does).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from tqdm import tqdm

from .expert import Expert
from .route import Route, RouteError, build_route, load_routes, random_route
from .scoring import STATUS_AGENT_CRASHED, RouteScorer, crashed, results
from .sensors import SensorFrame, Sensors, truth
from .town import Town, TownParams
from .tracking_eval import TrackingEval
from .world import World, WorldConfig

SUITES_DIR = Path(__file__).parent / "suites"
SUITES = ("smoke", "long10", "longest36")
STATUS_CUT = "Failed - Cut short by the time limit"


class AgentFailed(RuntimeError):
    """The agent cannot go on with its route (e.g. its service is gone); the message says why."""


class Agent(Protocol):
    needs_sensors: bool

    def reset(self, world: World) -> None: ...

    def act(self, world: World, frame: SensorFrame | None) -> tuple[float, float, float]: ...


class ExpertAgent:
    """The privileged expert as an agent."""

    needs_sensors = False

    def reset(self, world: World) -> None:
        self.expert = Expert(world)

    def act(self, world: World, frame: SensorFrame | None) -> tuple[float, float, float]:
        c = self.expert.act()
        return c.steer, c.throttle, c.brake


@dataclass
class Episode:
    town: Town
    route: Route
    world: World


def make_episode(spec: dict, repetition: int = 0) -> Episode:
    """Town, route and world of a route spec (see `route.load_routes`)."""
    params = TownParams(**spec["town"].get("params", {}))
    town = Town.generate(spec["town"]["seed"], params)
    route = build_route(town, spec["lanes"], spec["route_id"])
    cfg = WorldConfig(seed=spec["seed"] + 1000 * repetition, density=spec["density"], weather=spec["weather"],
                      daylight=spec["daylight"], scenarios=tuple(spec["scenarios"]))
    return Episode(town, route, World(town, route, cfg))


@dataclass
class Recording:
    """Where and how to record drives: `path` for one drive, or a stem for several
    (stem_<route>_r<repetition>.mcap); sensors as JPEG when the agent does not send its own;
    metadata for every file (suite, checkpoint digest, ...)."""

    path: Path
    jpeg: bool = False
    namespace: str = "m2da"
    vehicle: str = "ego"
    metadata: dict = dataclasses.field(default_factory=dict)
    many: bool = False

    def file_for(self, route_id: str, repetition: int) -> Path:
        if not self.many:
            return self.path
        return self.path.with_name(f"{self.path.stem}_{route_id}_r{repetition}{self.path.suffix or '.mcap'}")


def run_route(spec: dict, agent: Agent, index: int = 0, repetition: int = 0, render_dir: Path | None = None,
              render_every: float = 10.0, sensors: bool | None = None, progress: bool = False,
              time_limit_s: float | None = None, recording: Recording | None = None) -> dict:
    """Drive one route to its end and return its leaderboard record. time_limit_s: end the
    route after this much simulated time (status STATUS_CUT), e.g. for a quick look;
    recording: write the drive to an MCAP file (see recording.py). An agent that raises
    `AgentFailed` ends the route STATUS_AGENT_CRASHED, its message the record's `failure`."""
    ep = make_episode(spec, repetition)
    world = ep.world
    scorer = RouteScorer(ep.route.points, spec["route_id"])
    use_sensors = (agent.needs_sensors or recording is not None) if sensors is None else sensors
    log = None
    if recording is not None:
        from .recording import DriveLog, Recorder, software_version

        recorder = Recorder(recording.file_for(spec["route_id"], repetition))
        recorder.add_metadata("drive", {**recording.metadata, "route_id": spec["route_id"], "seed": spec["seed"],
                                        "town_seed": spec["town"]["seed"], "repetition": repetition,
                                        "software_version": software_version(), "agent": type(agent).__name__})
        recorder.add_metadata("route_spec", {"json": json.dumps(spec)})
        log = DriveLog(recorder, spec, ep.route, recording.namespace, recording.vehicle, recording.jpeg)
    suite_sensors = Sensors(world) if use_sensors or render_dir else None
    t0 = time.perf_counter()
    bar = tqdm(total=round(ep.route.length), desc=spec["route_id"], unit="m", leave=False, disable=not progress)
    next_render = 0.0
    tracking = failure = None
    try:
        agent.reset(world)
        while True:
            frame = suite_sensors.read() if suite_sensors is not None and (use_sensors or world.time >= next_render) \
                else None
            if render_dir is not None and frame is not None and world.time >= next_render:
                from .render import write_frame
                write_frame(Path(render_dir) / f"{spec['route_id']}_{world.step_count:06d}.png", world, frame)
                next_render += render_every
            steer, throttle, brake = agent.act(world, frame if agent.needs_sensors else None)
            if log is not None:
                log.frame(world, frame, agent)
            answer = getattr(agent, "last_response", None)
            if answer is not None and answer.objects is not None and frame is not None and answer.stamp == frame.stamp:
                tracking = tracking or TrackingEval()
                tracking.update(answer.objects, truth(world))
            status = scorer.step(world.step(steer, throttle, brake))
            if log is not None:
                log.step_done(scorer, frame.stamp)
            if status is None and time_limit_s is not None and world.time >= time_limit_s:
                status = scorer.finish(f"{STATUS_CUT} at {time_limit_s:g} s")
            if world.step_count % 100 == 0:
                bar.n = round(scorer.completion / 100 * ep.route.length)
                bar.refresh()
            if status:
                break
    except AgentFailed as exc:  # the route ends here, scored on what was driven
        failure = str(exc)
        scorer.finish(STATUS_AGENT_CRASHED)
    except BaseException:  # Ctrl-C, a bug: what was driven stays a readable recording
        if log is not None:
            log.recorder.close()
        raise
    bar.close()
    record = scorer.record(index, time.perf_counter() - t0)
    if failure is not None:
        record["failure"] = failure
    if hasattr(agent, "report"):
        record["agent"] = agent.report()
    if tracking is not None:
        record["tracking"] = tracking.summary()
    if log is not None:
        log.end(record, int(round(world.time * 1e9)))
        log.recorder.close()
        record["recording"] = {"path": str(log.recorder.path), "bytes": log.recorder.path.stat().st_size,
                               "record_ms_per_step": log.recorder.seconds * 1e3 / max(world.step_count, 1)}
    return record


def suite_path(suite: str) -> Path:
    if suite not in SUITES:
        raise ValueError(f"suite={suite!r}: expected one of {SUITES}")
    return SUITES_DIR / f"{suite}.json"


def run_suite(routes: list[dict], agent_factory, repetitions: int | list[int] = 1, render_dir: Path | None = None,
              progress: bool = True, time_limit_s: float | None = None, recording: Recording | None = None) -> dict:
    """Every route, `repetitions` times, or in the repetitions of those 0-based indices alone
    (traffic seeds differ per repetition; `make_episode`): the results file. Each record
    keeps its repetition's index under 'repetition', for `merge_results`."""
    indices = list(range(repetitions)) if isinstance(repetitions, int) else list(repetitions)
    if recording is not None:
        recording = dataclasses.replace(recording, many=len(routes) * len(indices) > 1)
    reps = []
    for rep in indices:
        records = []
        for i, spec in enumerate(tqdm(routes, desc=f"repetition {rep + 1}", disable=not progress)):
            record = run_route(spec, agent_factory(), i, rep, render_dir, progress=progress,
                               time_limit_s=time_limit_s, recording=recording)
            records.append({**record, "repetition": rep})
        reps.append(records)
    return results(reps)


def load_suite(suite: str | None = None, route_file: str | None = None) -> list[dict]:
    if (suite is None) == (route_file is None):
        raise ValueError("give exactly one of a suite or a route file")
    return load_routes(suite_path(suite) if suite else route_file)


def suite_routes(suite: str) -> tuple[str, list[dict]]:
    """(the name its results files take, its routes) for a suite of SUITES or the path of a
    route file (JSON, as `m2da-sim run --routes` takes), whose stem names its files."""
    if suite in SUITES:
        return suite, load_suite(suite)
    if Path(suite).suffix != ".json" or not Path(suite).is_file():
        raise RouteError(f"suite {suite!r}: expected one of {list(SUITES)} or a route file (.json) that exists")
    return Path(suite).stem, load_suite(route_file=suite)


def random_spec(seed: int, min_length: float = 300.0, max_length: float = 600.0) -> dict:
    """A one-route spec: a random route in the default town of `seed`, normal traffic, clear noon."""
    params = TownParams()
    route = random_route(Town.generate(seed, params), np.random.default_rng(seed), min_length, max_length,
                         f"seed{seed}")
    return {"route_id": route.route_id, "town": {"seed": seed, "params": dataclasses.asdict(params)},
            "lanes": route.lane_ids, "weather": "clear", "daylight": "noon", "density": "normal", "scenarios": [],
            "seed": seed}


def summary_table(out: dict) -> str:
    """A per-route table and the global line, for the terminal."""
    lines = [f"{'route':<22}{'status':<40}{'DS':>8}{'RC':>8}{'IS':>7}  infractions"]
    for r in out["_checkpoint"]["records"]:
        s = r["scores"]
        inf = ", ".join(f"{k}:{len(v)}" for k, v in r["infractions"].items() if v)
        lines.append(f"{r['route_id']:<22}{r['status']:<40}{s['score_composed']:>8.1f}{s['score_route']:>8.1f}"
                     f"{s['score_penalty']:>7.2f}  {inf}")
    rep = out["repetitions"]["scores"]
    lines.append(f"global over {out['repetitions']['count']} repetition(s): "
                 f"DS {rep['score_composed']['mean']:.1f} +- {rep['score_composed']['std']:.1f}, "
                 f"RC {rep['score_route']['mean']:.1f} +- {rep['score_route']['std']:.1f}, "
                 f"IS {rep['score_penalty']['mean']:.3f} +- {rep['score_penalty']['std']:.3f}")
    agents = [r["agent"] for r in out["_checkpoint"]["records"] if "agent" in r]
    if agents:
        frames, missed = sum(a["frames"] for a in agents), sum(a["no_answer"] for a in agents)
        p50 = float(np.median([a["latency_ms"]["p50"] for a in agents]))
        answered = "each answered" if missed == 0 else f"{missed} without an answer in time (braked)"
        lines.append(f"service: {frames} frames, {answered}, latency p50 {p50:.0f} ms (median over routes)")
    tracked = [r["tracking"] for r in out["_checkpoint"]["records"] if r.get("tracking", {}).get("matches")]
    if tracked:
        matches = sum(t["matches"] for t in tracked)
        pos = sum(t["position_error_mean_m"] * t["matches"] for t in tracked) / matches
        vel = sum(t["velocity_error_mean_mps"] * t["matches"] for t in tracked) / matches
        lines.append(f"tracked agents vs truth: {matches} matches, position error {pos:.2f} m, velocity error "
                     f"{vel:.2f} m/s, {sum(t['identity_switches'] for t in tracked)} identity switches, "
                     f"{sum(t['missed_actors'] for t in tracked)} missed")
    per_km = out["_checkpoint"]["global_record"]["infractions"]
    lines.append("per km: " + ", ".join(f"{k} {v:.2f}" for k, v in per_km.items() if v))
    return "\n".join(lines + failed_routes(out))


def failed_routes(out: dict) -> list[str]:
    """A line for each route of the results `out` whose agent could not go on: route, index, status, why."""
    return [f"{r['route_id']} (index {r['index']}) {r['status']}: {r['failure']}"
            for r in crashed(out["_checkpoint"]["records"])]

