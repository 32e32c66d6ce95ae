"""The privileged rule-based expert, in the manner of CARLA's autopilots.

It follows its route at 4 m/s (3 m/s in junctions) with pure-pursuit steering (changing
lanes around an obstacle that blocks its lane where the road has another), stops for
red and yellow lights and at stop signs, and forecasts every other actor with a
constant-velocity model over the next 3 s: where the ego's swept box along the route
would meet an actor's forecast box, it slows so as to stop short of that point.
Deterministic: it reads only the world's state.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from m2da.geometry import boxes_overlap, wrap_angle

from .town import STOP_LINE_SETBACK, advance_along
from .world import World

CRUISE, JUNCTION_SPEED = 4.0, 3.0
COMFORT_DECEL = 2.0  # m/s^2 the expert plans its stops with
STOPPING_MARGIN = 1.5  # m/s: a junction's cap within this of the ego's speed counts as stopping for it
HORIZON = np.arange(0.0, 3.01, 0.25)  # s


@dataclass
class ExpertControl:
    steer: float
    throttle: float
    brake: float
    target_speed: float
    reason: str


class Expert:
    """late_stop(junction id, road) -> m past its stop line to stand at that light (default
    none): `collect` moves some stops forward, so that the data holds frames standing in the
    crosswalk at red, where a learnt stop that began late leaves the car. green_wait(junction
    id, road) -> s to go on standing once a light the expert stood for turns green (default
    none), so that it holds frames standing before the line at green too: without them the
    red light head learnt that a car standing there sees red (standing at green it read a
    median 0.55 0-2 m before lines and 0.72 2-5 m before them, session 30)."""

    def __init__(self, world: World, late_stop: Callable[[int, int], float] | None = None,
                 green_wait: Callable[[int, int], float] | None = None):
        self.world = world
        self.late_stop = late_stop or (lambda junction, road: 0.0)
        self.green_wait = green_wait or (lambda junction, road: 0.0)
        self.stood_for: tuple[int, int] | None = None  # the (junction, road) of the light it last stood for
        self.go_at: float | None = None  # when it goes on at that light's green (s)
        self.index = 0  # progress along the route's points
        self.stopped_signs: set[int] = set()  # route indices of the junction entries it has stopped for
        self.light_decision: dict[tuple[int, int], str] = {}  # (junction, road) -> 'stop' or 'go' on yellow
        self.stop_wait_until: float | None = None
        self.junction_limit, self.junction_reason = math.inf, ""  # the next junction's cap (m/s) and why
        self.junction_distance = math.inf  # m from the front bumper to that junction's stop line
        self.s = world.route.s
        self.path = self._detour(world.route.points.copy())

    def act(self) -> ExpertControl:
        w, route = self.world, self.world.route
        ego = w.ego
        self.index = advance_along(self.path, self.index, ego.position, window=20)
        here = self.s[self.index]

        ahead = np.searchsorted(self.s, here + 8.0)
        target, reason = (JUNCTION_SPEED if route.in_junction[self.index:ahead + 1].any() else CRUISE), "cruise"
        junction = self._junction_limit(here)
        self.junction_limit, self.junction_reason = junction  # why: 'red_light', 'yellow_light', 'stop_sign' or ''
        for limit, why in (junction, self._hazard_limit(here)):
            if limit < target:
                target, reason = limit, why

        look = max(3.0, 1.2 * ego.speed)
        aim = self.path[min(np.searchsorted(self.s, here + look), len(self.path) - 1)]
        d = aim - ego.position
        alpha = wrap_angle(math.atan2(d[1], d[0]) - ego.yaw)
        wheel = math.atan2(2 * w.ego_params.wheelbase * math.sin(alpha), max(np.hypot(*d), 1e-3))
        steer = float(np.clip(wheel / w.ego_params.max_steer, -1.0, 1.0))
        accel = 1.5 * (target - ego.speed)
        if target < 0.05:
            return ExpertControl(steer, 0.0, 1.0, 0.0, reason)
        throttle = float(np.clip(accel / w.ego_params.max_accel + 0.05, 0.0, 0.75)) if accel > -0.3 else 0.0
        brake = float(np.clip(-accel / w.ego_params.max_brake, 0.0, 1.0)) if accel < -0.5 else 0.0
        return ExpertControl(steer, throttle, brake, target, reason)

    def light_says_stop(self, within: float) -> bool:
        """A red light, or a yellow one the expert stops for, governs the ego's lane and its
        stop line is at most `within` m ahead (or just passed, before the junction): what the
        front camera shows, whatever the ego's speed."""
        return self.junction_reason in ("red_light", "yellow_light") and self.junction_distance <= within

    def stopping_for(self) -> str:
        """'red_light', 'yellow_light' or 'stop_sign' while that junction makes the expert stop now:
        its cap is below the ego's speed plus STOPPING_MARGIN, so braking has begun or the ego waits
        at the line (from 4 m/s that is the last 8.6 m before the line; standing, the last 1.6 m).
        '' farther out, where a light or sign is ahead but not yet a reason to brake."""
        if self.junction_reason and self.junction_limit < self.world.ego.speed + STOPPING_MARGIN:
            return self.junction_reason
        return ""

    def _detour(self, path: np.ndarray) -> np.ndarray:
        """The route's points with a lane change around every obstacle that blocks a lane of a
        multi-lane road: shifted into the next lane from 20 m before it to 12 m past it, with
        10 m ramps. The hazard check then waits for a gap in that lane."""
        w = self.world
        for a in w.actors:
            if a.behaviour != "obstacle":
                continue
            k = int(np.argmin(np.linalg.norm(path - a.state.position, axis=1)))
            if np.hypot(*(path[k] - a.state.position)) > (a.width + w.ego_params.width) / 2:
                continue  # not in the way
            lane = w.town.lanes[int(w.route.lanes[k])]
            if not lane.neighbors:
                continue
            other = w.town.lanes[lane.neighbors[0]].points
            near = other[np.argmin(np.linalg.norm(other - path[k], axis=1))]
            shift = near - path[k]
            ds = self.s - self.s[k]
            ramp = np.clip(np.minimum((ds + 30.0) / 10.0, (22.0 - ds) / 10.0), 0.0, 1.0)
            path = path + ramp[:, None] * shift
        return path

    def _stop_speed(self, distance: float) -> float:
        """Highest speed from which the expert still stops within `distance` m."""
        return math.sqrt(2 * COMFORT_DECEL * max(distance, 0.0))

    def _junction_limit(self, here: float) -> tuple[float, str]:
        """Speed cap from the next junction's light or stop sign on the route."""
        w, route = self.world, self.world.route
        entry = route.next_approach(self.index)  # a junction's entry, or the route's end before one
        self.junction_distance = math.inf
        if entry is None:
            return math.inf, ""
        distance = self.s[entry] - here - w.ego_params.length / 2 - STOP_LINE_SETBACK  # front bumper to stop line
        self.junction_distance = distance
        if distance > 40:
            return math.inf, ""
        lane = w.town.lanes[int(route.lanes[entry - 1])]
        if lane.is_connector:
            return math.inf, ""
        jn = w.town.junctions[lane.end_junction]
        if jn.control == "lights":
            state = jn.light_state(lane.road, w.time)
            key = (jn.id, lane.road)
            if state == "green":
                self.light_decision.pop(key, None)
                if self.stood_for == key:
                    self.go_at = w.time + self.green_wait(*key) if self.go_at is None else self.go_at
                    if w.time < self.go_at:
                        return 0.0, "green_wait"
                self.stood_for = self.go_at = None
            elif state == "yellow" and key not in self.light_decision:  # decide once, then keep to it
                self.light_decision[key] = "stop" if w.ego.speed ** 2 / (2 * 4.0) < distance else "go"
            going = self.light_decision.get(key) == "go" and (state == "yellow" or distance < 0.5)
            if state != "green" and not going:
                if w.ego.speed < 0.1:
                    self.stood_for = key
                past = self.late_stop(jn.id, lane.road)
                return self._stop_speed(distance + past - 1.0), f"{state}_light"  # 1 m for the speed loop's lag
        elif jn.control == "stop" and entry not in self.stopped_signs:  # a route may pass one sign twice
            if w.ego.speed < 0.1 and distance < 3.0:
                if self.stop_wait_until is None:
                    self.stop_wait_until = w.time + 1.5
                if w.time >= self.stop_wait_until:
                    self.stopped_signs.add(entry)
                    self.stop_wait_until = None
                    return math.inf, ""
            return self._stop_speed(distance - 1.0), "stop_sign"
        return math.inf, ""

    def _hazard_limit(self, here: float) -> tuple[float, str]:
        """Speed cap from actors whose forecast boxes meet the ego's along the route."""
        w = self.world
        boxes, kinds, vel, _ = w.actor_arrays()
        if len(boxes) == 0:
            return math.inf, ""
        rel = w.to_ego(boxes[:, :2])
        # movers ahead or beside (not behind); static things only ahead of the front bumper,
        # since braking cannot help with a parked car alongside
        ahead_of = np.where(kinds == "static", w.ego_params.length / 2, -1.0)
        near = (np.hypot(rel[:, 0], rel[:, 1]) < 40) & (rel[:, 0] > ahead_of)
        if not near.any():
            return math.inf, ""
        boxes, vel, kinds = boxes[near], vel[near], kinds[near]
        speed = max(w.ego.speed, 1.0)
        best = math.inf
        moving = (kinds != "static")[:, None]
        margin = np.where(moving, [0.0, 0.0, 0.0, 1.0, 0.4], [0.0, 0.0, 0.0, 0.2, -0.4])  # statics: ego inflation only
        for t in HORIZON:
            dist = here + speed * t
            k = min(int(np.searchsorted(self.s, dist)), len(self.s) - 1)
            k2 = min(k + 1, len(self.s) - 1)
            seg = self.path[k2] - self.path[max(k2 - 1, 0)]
            ego_box = np.array([*self.path[k], math.atan2(seg[1], seg[0]),
                                w.ego_params.length + 1.0, w.ego_params.width + 0.4])
            if t == 0.0:
                ego_box = np.array([w.ego.x, w.ego.y, w.ego.yaw, w.ego_params.length + 1.0, w.ego_params.width + 0.4])
            future = boxes.copy() + margin
            future[:, :2] += vel * t
            hit = boxes_overlap(ego_box[None], future)[0]
            if hit.any():
                gap = self.s[k] - here - w.ego_params.length
                best = min(best, self._stop_speed(gap - 1.0) if t > 0 else 0.0)
                break
        return best, "hazard"
