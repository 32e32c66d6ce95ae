"""CARLA Leaderboard 1.0 scoring of one route, and the global record over routes.

The world reports what happened each step (`StepReport`); `RouteScorer` applies the
leaderboard's rules and ends the route when they say so:

- route completion: 1 m route points passed in order (a point is passed once the ego is
  ahead of it along the route's direction; only the next `window + 1` points are tried);
- collisions with pedestrians (x0.50), vehicles (x0.60) and static objects (x0.65: parked
  cars, props, the poles of lights and signs), as the
  leaderboard's CollisionTest counts them: not the actor of the last one counted within 5 s
  of it, and none while the ego is within 3 m of where one was counted (a place is
  forgotten once the ego is 5 m from it), so a car standing against a prop counts once;
  red light (x0.70, the car's tail crossing the stop line on red, once a light in a row, as
  the leaderboard's RunningRedLightTest: `world.red_light_crossed`); stop
  sign (x0.80, leaving a stop zone without having gone below 0.1 m/s in it); outside route
  lanes (x(1 - p/100), p the percentage of driven distance outside the route's lanes);
- blocked (below 0.1 m/s for 180 s), timeout (0.8 s/m x length + 5 s) and route deviation
  (30 m from the route) end the route; so does an agent that cannot go on (`finish` with
  STATUS_AGENT_CRASHED), scored on what it drove, and listed, with what went wrong, under
  the global record's `meta.exceptions` as (route id, index, status: failure).

Driving score = route completion x infraction penalty. Results use the leaderboard's JSON
layout (`_checkpoint.global_record`, `_checkpoint.records`), so its tooling reads them.
Global infractions are per km as in TransFuser's result parser: the sum of counts over the
sum of km driven (route length x completion).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .town import arc_length

PENALTY = {"collisions_pedestrian": 0.50, "collisions_vehicle": 0.60, "collisions_layout": 0.65,
           "red_light": 0.70, "stop_infraction": 0.80}
INFRACTIONS = ("collisions_pedestrian", "collisions_vehicle", "collisions_layout", "red_light",
               "stop_infraction", "outside_route_lanes", "route_dev", "route_timeout", "vehicle_blocked")
COLLISION_KINDS = {"pedestrian": "collisions_pedestrian", "vehicle": "collisions_vehicle",
                   "static": "collisions_layout"}
STATUS_COMPLETED = "Completed"
STATUS_BLOCKED = "Failed - Agent got blocked"
STATUS_TIMEOUT = "Failed - Agent timed out"
STATUS_DEVIATED = "Failed - Agent deviated from the route"
STATUS_AGENT_CRASHED = "Failed - Agent crashed"  # it could not go on (e.g. its service was lost)


@dataclass(frozen=True)
class ScoringRules:
    """The leaderboard's constants (seconds, metres, m/s)."""

    window: int = 2
    collision_repeat_s: float = 5.0
    collision_ignore_m: float = 3.0
    collision_forget_m: float = 5.0
    blocked_speed: float = 0.1
    blocked_s: float = 180.0
    seconds_per_meter: float = 0.8
    initial_seconds: float = 5.0
    max_deviation_m: float = 30.0
    stop_speed: float = 0.1


@dataclass
class StepReport:
    """What the world saw in one step. Positions in the world frame (m).

    collisions: (actor_id, kind) pairs touching the ego this step, kind one of
    'pedestrian', 'vehicle', 'static' (a light's or sign's pole: a negative id);
    red_lights: ids of lights whose stop line the ego's tail crossed on red this step; stop_zone: id
    of the stop-sign zone the ego is in, or None; in_route_lanes: whether the ego is on a
    lane of its route (not off-road, not on the opposite lane); distance: metres driven this
    step.
    """

    time: float
    position: tuple[float, float]
    speed: float
    distance: float = 0.0
    collisions: list[tuple[int, str]] = field(default_factory=list)
    red_lights: list[int] = field(default_factory=list)
    stop_zone: int | None = None
    in_route_lanes: bool = True


class RouteScorer:
    """Score one route. `step(report)` returns None while the route goes on, or the final
    status once it ends; `record()` gives the leaderboard's record of the route."""

    def __init__(self, route: np.ndarray, route_id: str, rules: ScoringRules = ScoringRules()):
        route = np.asarray(route, dtype=float)
        if route.ndim != 2 or route.shape[1] != 2 or len(route) < 2 or not np.all(np.isfinite(route)):
            raise ValueError(f"route {route_id!r}: points of shape {route.shape}: expected (N >= 2, 2) finite")
        self.route, self.route_id, self.rules = route, route_id, rules
        seg = np.diff(route, axis=0)
        self.cum = arc_length(route)
        self.length = float(self.cum[-1])
        self.direction = np.vstack([seg, seg[-1:]]) / np.maximum(np.linalg.norm(np.vstack([seg, seg[-1:]]),
                                                                                axis=1, keepdims=True), 1e-9)
        self.timeout = rules.seconds_per_meter * self.length + rules.initial_seconds
        self.index = 0
        self.infractions: dict[str, list[str]] = {k: [] for k in INFRACTIONS}
        self.status: str | None = None
        self.time = 0.0
        self.driven = 0.0
        self.outside = 0.0
        self._hit_places: list[np.ndarray] = []  # where collisions were counted (world frame, m)
        self._last_actor: int | None = None
        self._last_hit_time = 0.0
        self._slow_since: float | None = None
        self._zone: int | None = None
        self._zone_stopped = False

    @property
    def completion(self) -> float:
        """Route completion in percent."""
        return 100.0 if self.status == STATUS_COMPLETED else 100.0 * self.cum[self.index] / self.length

    def step(self, r: StepReport) -> str | None:
        if self.status is not None:
            return self.status
        if not all(map(math.isfinite, (*r.position, r.speed, r.distance, r.time))):
            raise ValueError(f"route {self.route_id!r}: step report with non-finite values: {r}")
        rules, self.time = self.rules, r.time
        where = f"at (x={r.position[0]:.1f}, y={r.position[1]:.1f}), t={r.time:.1f} s"
        pos = np.asarray(r.position, dtype=float)
        for i in range(self.index, min(self.index + rules.window + 1, len(self.route))):
            if np.dot(pos - self.route[i], self.direction[i]) > 0:
                self.index = i
        self._count_collisions(r, pos, where)
        for light in r.red_lights:
            self.infractions["red_light"].append(f"Agent ran a red light {light} {where}")
        self._stop_sign(r, where)
        self.driven += r.distance
        if not r.in_route_lanes:
            self.outside += r.distance

        if self.index >= len(self.route) - 1:
            return self._end(STATUS_COMPLETED)
        deviation = float(np.min(np.linalg.norm(self.route - pos, axis=1)))
        if deviation > rules.max_deviation_m:
            self.infractions["route_dev"].append(f"Agent deviated from the route {where}")
            return self._end(STATUS_DEVIATED)
        if r.speed < rules.blocked_speed:
            self._slow_since = r.time if self._slow_since is None else self._slow_since
            if r.time - self._slow_since >= rules.blocked_s:
                self.infractions["vehicle_blocked"].append(f"Agent got blocked {where}")
                return self._end(STATUS_BLOCKED)
        else:
            self._slow_since = None
        if r.time >= self.timeout:
            self.infractions["route_timeout"].append(f"Route timeout ({self.timeout:.1f} s) {where}")
            return self._end(STATUS_TIMEOUT)
        return None

    def _count_collisions(self, r: StepReport, pos: np.ndarray, where: str) -> None:
        rules = self.rules
        self._hit_places = [p for p in self._hit_places if np.hypot(*(pos - p)) <= rules.collision_forget_m]
        if self._last_actor is not None and r.time - self._last_hit_time > rules.collision_repeat_s:
            self._last_actor = None
        for actor, kind in r.collisions:
            if kind not in COLLISION_KINDS:
                raise ValueError(f"collision kind {kind!r}: expected one of {sorted(COLLISION_KINDS)}")
            if actor == self._last_actor or any(np.hypot(*(pos - p)) <= rules.collision_ignore_m
                                                for p in self._hit_places):
                continue
            self.infractions[COLLISION_KINDS[kind]].append(
                f"Agent collided against object with type={kind} and id={actor} {where}")
            self._hit_places.append(pos)
            self._last_actor, self._last_hit_time = actor, r.time

    def _stop_sign(self, r: StepReport, where: str) -> None:
        if r.stop_zone != self._zone:
            if self._zone is not None and not self._zone_stopped:
                self.infractions["stop_infraction"].append(f"Agent ran a stop sign {self._zone} {where}")
            self._zone, self._zone_stopped = r.stop_zone, False
        if self._zone is not None and r.speed < self.rules.stop_speed:
            self._zone_stopped = True

    def _end(self, status: str) -> str:
        self.status = status
        return status

    def finish(self, status: str | None = None) -> str:
        """End the route now with `status` (timeout by default), e.g. when a run is cut short."""
        if self.status is None:
            self._end(status or STATUS_TIMEOUT)
        return self.status

    @property
    def outside_lanes_percent(self) -> float:
        return 100.0 * self.outside / self.driven if self.driven > 0 else 0.0

    @property
    def penalty(self) -> float:
        p = 1.0
        for key, factor in PENALTY.items():
            p *= factor ** len(self.infractions[key])
        return p * (1 - self.outside_lanes_percent / 100)

    def record(self, index: int, duration_system: float) -> dict:
        """The leaderboard's route record."""
        infractions = {k: list(v) for k, v in self.infractions.items()}
        if self.outside > 0:
            infractions["outside_route_lanes"] = [
                f"Agent went outside its route lanes for about {self.outside:.1f} m, "
                f"{self.outside_lanes_percent:.2f}% of the completed route"]
        rc = self.completion
        return {
            "index": index,
            "route_id": self.route_id,
            "status": self.status or "Started",
            "infractions": infractions,
            "scores": {"score_composed": max(rc * self.penalty, 0.0), "score_route": rc,
                       "score_penalty": self.penalty},
            "meta": {"route_length": self.length, "duration_game": self.time, "duration_system": duration_system},
            "num_infractions": sum(len(v) for v in infractions.values()),
        }


def crashed(records: list[dict]) -> list[dict]:
    """The route records whose agent could not go on (they hold its `failure`)."""
    return [r for r in records if "failure" in r]


def global_record(records: list[dict]) -> dict:
    """Means over routes of DS, RC and IS; infractions per km (sum of counts / sum of km driven)."""
    if not records:
        raise ValueError("no route records to summarise")
    km = sum(r["meta"]["route_length"] * r["scores"]["score_route"] / 100 for r in records) / 1000
    km = max(km, 1e-3)
    scores = {k: float(np.mean([r["scores"][k] for r in records]))
              for k in ("score_composed", "score_route", "score_penalty")}
    std = {k: float(np.std([r["scores"][k] for r in records])) for k in scores}
    return {
        "index": -1, "route_id": -1,
        "status": STATUS_COMPLETED if all(r["status"] == STATUS_COMPLETED for r in records) else "Failed",
        "infractions": {k: sum(len(r["infractions"][k]) for r in records) / km for k in INFRACTIONS},
        "scores": scores,
        "scores_std_dev": std,
        "meta": {"exceptions": [(r["route_id"], r["index"], f"{r['status']}: {r['failure']}")
                                for r in crashed(records)], "km_driven": km,
                 "total_length": sum(r["meta"]["route_length"] for r in records),
                 "duration_game": sum(r["meta"]["duration_game"] for r in records),
                 "duration_system": sum(r["meta"]["duration_system"] for r in records)},
    }


def results(repetitions: list[list[dict]]) -> dict:
    """The results file: the last repetition's records, the global record, and the mean and
    std of the global DS / RC / IS over repetitions under `repetitions`."""
    if not repetitions or not all(repetitions):
        raise ValueError("no repetitions to summarise")
    per_rep = [global_record(recs) for recs in repetitions]
    summary = {k: {"mean": float(np.mean([g["scores"][k] for g in per_rep])),
                   "std": float(np.std([g["scores"][k] for g in per_rep]))}
               for k in ("score_composed", "score_route", "score_penalty")}
    all_records = [r for recs in repetitions for r in recs]
    g = global_record(all_records)
    return {"_checkpoint": {"global_record": g, "progress": [len(repetitions[-1]), len(repetitions[-1])],
                            "records": all_records},
            "repetitions": {"count": len(repetitions), "scores": summary},
            "entry_status": "Finished", "eligible": True,
            "values": [f"{g['scores']['score_composed']:.3f}", f"{g['scores']['score_route']:.3f}",
                       f"{g['scores']['score_penalty']:.3f}"] + [f"{g['infractions'][k]:.3f}" for k in INFRACTIONS],
            "labels": ["Avg. driving score", "Avg. route completion", "Avg. infraction penalty"]
                      + [k.replace("_", " ") + " per km" for k in INFRACTIONS]}

