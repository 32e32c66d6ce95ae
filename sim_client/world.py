"""The simulated world: a town, the ego vehicle, NPC vehicles, pedestrians, props, traffic
lights and stop signs, stepped at 20 Hz and deterministic for a seed.

NPC vehicles follow random lane paths with IDM speed control and pure-pursuit steering,
stop for red and yellow lights and at stop signs, and brake for whatever is in their lane
ahead (the ego included). Beyond LOD_DISTANCE from the ego they re-plan their speed every
LOD_EVERY steps only, as CARLA's hybrid mode spares far actors. Pedestrians walk the
sidewalks; at a sidewalk's end they turn back or cross at the crosswalk, once no
vehicle is close, and step round a standing NPC in their way. Parked cars and props stand
beside the roads. Scenario actors (`SCENARIOS`) are placed along the ego's route; those
that wait for the ego (`World._wait`) stand where they were placed, seen and in the way like
any car, until it comes near, until it has stood near them EGO_PATIENCE s, or until an NPC
standing in a junction waits for one of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from m2da.geometry import boxes_overlap, heading_vector, point_box_gap, to_frame, wrap_angle

from . import vehicle
from .route import Route
from .scene import Ground
from .scoring import StepReport
from .town import (
    LANE_WIDTH,
    SIDEWALK_WIDTH,
    STOP_LINE_SETBACK,
    STOP_ZONE,
    Town,
    advance_along,
    arc_length,
    offset_polyline,
)

SCENARIOS = ("pedestrian_step_out", "red_light_runner", "slow_lead", "cut_in", "unprotected_left", "obstacle")
DENSITIES = {"empty": (0, 0), "light": (8, 10), "normal": (20, 25), "dense": (40, 50)}
NPC_CRUISE = (5.0, 8.0)  # m/s range of NPC desired speeds
EGO = vehicle.VehicleParams()
GAP_MARGIN = 0.3  # m an NPC keeps clear of the boxes in its path
WALKER_MARGIN = 0.3  # m a walker keeps clear of the ego's box and of a moving NPC's
NPC_STANDING = 0.1  # m/s: an NPC slower than this stands
LOD_DISTANCE, LOD_EVERY = 70.0, 4  # NPCs this far from the ego re-plan their speed every 4th step
CUT_IN_HEADING = math.radians(30)  # a cut_in NPC cuts in only driving within this of the ego's heading
OBSTACLE_CLEAR = (30.0, 25.0)  # m from its lane's start and end: the expert's lane change round it fits
EGO_PATIENCE = 5.0  # s the ego stands within a waiting scenario actor's trigger distance before that starts it
PULL_OUT_GAP = 20.0  # m: an NPC pulls out round the broken-down car only with the ego no nearer behind
DETOUR = np.radians(np.arange(15, 180, 15))  # turns (rad) a walker tries to step round a standing NPC in its way


def red_light_crossed(town: Town, pose: tuple[float, float, float], length: float, time: float) -> int | None:
    """The light (junction id x 100 + the road it faces) whose stop line the tail of a car at
    `pose` (x, y m, yaw rad) and `length` m long crosses on red at `time` s, or None; as the
    CARLA leaderboard's RunningRedLightTest counts it: the segment from 0.8 of the half length
    behind the centre to 1 m behind the back crosses the line (`STOP_LINE_SETBACK` m before
    the junction, 0.4 lane widths either side of the lane's centre) of the lane the segment's
    back end is on, driven the lane's way. Until session 24 a light counted where the centre
    entered the junction on red: a car that crossed the line at green and cut the corner
    counted once its centre reached the junction's circle, at red (`long10` route 8, 159.9 s)."""
    x, y, yaw = pose
    forward = heading_vector(yaw)
    close = np.array([x, y]) - 0.8 * length / 2 * forward
    far = np.array([x, y]) - (length / 2 + 1.0) * forward
    hit = town.locate(far, yaw)
    if hit is None or town.lanes[hit[0]].is_connector:
        return None
    lane = town.lanes[hit[0]]
    junction = town.junctions[lane.end_junction]
    if junction.light_state(lane.road, time) != "red":
        return None
    line, h = lane.stop_line()
    along, across = heading_vector(h), np.array([-math.sin(h), math.cos(h)])
    a_close, a_far = (close - line) @ along, (far - line) @ along
    if not a_far < 0 <= a_close:
        return None
    t = a_far / (a_far - a_close)  # where along the segment, from its back end, it meets the line
    lateral = ((far + t * (close - far)) - line) @ across
    return junction.id * 100 + lane.road if abs(lateral) <= 0.4 * LANE_WIDTH else None


class RedLightTest:
    """step(town, pose, length, time) -> the light the car runs this step (`red_light_crossed`),
    or None; a light counts once in a row, as in the leaderboard. The world's scorer and
    `m2da-mcap redlights`' replay of a recording both count with it."""

    def __init__(self):
        self.last: int | None = None  # the light last counted: not counted again in a row

    def step(self, town: Town, pose: tuple[float, float, float], length: float, time: float) -> int | None:
        light = red_light_crossed(town, pose, length, time)
        if light is None or light == self.last:
            return None
        self.last = light
        return light


@dataclass
class Actor:
    """Anything with a box: kind 'vehicle', 'pedestrian' or 'static' (parked cars, props).
    Dimensions in metres; state as a VehicleState (pedestrians and props use x, y, yaw, speed)."""

    id: int
    kind: str
    length: float
    width: float
    height: float
    state: vehicle.VehicleState
    color: tuple[int, int, int]
    behaviour: str = "npc"  # 'npc', 'walker', 'parked', 'prop', or a scenario name
    path: np.ndarray | None = None  # (N, 2) polyline the actor follows
    path_lanes: np.ndarray | None = None  # lane id per path point (vehicles)
    progress: int = 0  # index into path
    cruise: float = 0.0
    wait_until: float = 0.0
    stopped_at: set = field(default_factory=set)
    trigger: float = 0.0  # scenario: ego distance (m) that starts it
    trigger_ahead: float = math.inf  # scenario: and at most this far ahead of the ego (m, its frame)
    active: bool = True
    launch_speed: float = 0.0  # m/s a waiting scenario actor sets off at (`World._wait`)
    blocker: int | None = None  # id of what stopped this NPC last step (0: the ego)
    params: vehicle.VehicleParams = EGO
    accel_cmd: float | None = None  # the last IDM acceleration (m/s^2)
    road: int = -1  # walkers: the road whose sidewalk they walk, and its side (+1 right, -1 left)
    side: float = 0.0
    crossing: bool = False  # walkers: on a crosswalk; cut-in NPCs: has cut in

    @property
    def box_row(self) -> list[float]:
        return [self.state.x, self.state.y, self.state.yaw, self.length, self.width]

    @property
    def box(self) -> np.ndarray:
        return np.array(self.box_row)

    @property
    def velocity_row(self) -> list[float]:
        return [self.state.speed * math.cos(self.state.yaw), self.state.speed * math.sin(self.state.yaw)]


@dataclass(frozen=True)
class WorldConfig:
    seed: int = 0
    density: str = "normal"
    weather: str = "clear"
    daylight: str = "noon"
    scenarios: tuple[str, ...] = ()

    def __post_init__(self):
        if self.density not in DENSITIES:
            raise ValueError(f"density={self.density!r}: expected one of {sorted(DENSITIES)}")
        for s in self.scenarios:
            if s not in SCENARIOS:
                raise ValueError(f"scenario {s!r}: expected one of {SCENARIOS}")


class World:
    """step(steer, throttle, brake) advances 0.05 s and returns the scorer's StepReport."""

    def __init__(self, town: Town, route: Route, cfg: WorldConfig, ego_params: vehicle.VehicleParams = EGO):
        self.town, self.route, self.cfg, self.ego_params = town, route, cfg, ego_params
        self.ground = Ground(town)
        self._poles = self.ground.poles  # layout the ego can hit: ids -1, -2, ... (actors count from 1)
        self.rng = np.random.default_rng(cfg.seed)
        self.time = 0.0
        self.step_count = 0
        self._ego_stood = 0.0  # s the ego has stood (< NPC_STANDING) up to now
        p0, p1 = route.points[0], route.points[min(3, len(route.points) - 1)]
        self.ego = vehicle.VehicleState(float(p0[0]), float(p0[1]), math.atan2(p1[1] - p0[1], p1[0] - p0[0]))
        self.actors: list[Actor] = []
        self._red_light_test = RedLightTest()
        n_vehicles, n_walkers = DENSITIES[cfg.density]
        self._spawn_parked()
        for _ in range(n_vehicles):
            self._spawn_npc()
        for _ in range(n_walkers):
            self._spawn_walker()
        for k, name in enumerate(cfg.scenarios):  # spread along the route, 25 m apart at least
            self._spawn_scenario(name, min(self.route.length * (k + 1) / (len(cfg.scenarios) + 1), 80.0 + 60.0 * k))

    # --- spawning --------------------------------------------------------------------
    def _next_id(self) -> int:
        return len(self.actors) + 1

    def _clear(self, xy, radius: float) -> bool:
        if np.hypot(*(np.asarray(xy) - self.ego.position)) < radius + 8.0:
            return False
        return all(np.hypot(*(np.asarray(xy) - a.state.position)) >= radius for a in self.actors)

    def _lane_path(self, lane_id: int, start: int, length: float = 400.0, prefer: str | None = None):
        """A random path of lanes from (lane, point index): points and lane ids. `prefer`: the
        turn to take at the first junction when there is one."""
        pts, ids, lane = [], [], self.town.lanes[lane_id]
        pts.append(lane.points[start:])
        ids.append(np.full(len(pts[-1]), lane.id))
        total = lane.length - lane.s[start]
        while total < length and lane.successors:
            options = [n for n in lane.successors if self.town.lanes[n].turn == prefer] or lane.successors
            prefer = None
            lane = self.town.lanes[int(self.rng.choice(options))]
            pts.append(lane.points[1:])
            ids.append(np.full(len(pts[-1]), lane.id))
            total += lane.length
        return np.vstack(pts), np.concatenate(ids)

    def _spawn_npc(self, lane_id: int | None = None, index: int | None = None, behaviour: str = "npc",
                   cruise: float | None = None, prefer: str | None = None) -> Actor | None:
        road_lanes = [lane for lane in self.town.lanes if not lane.is_connector and lane.length > 10]
        for _ in range(20):
            lane = self.town.lanes[lane_id] if lane_id is not None else road_lanes[self.rng.integers(len(road_lanes))]
            i = index if index is not None else int(self.rng.integers(0, max(len(lane.points) - 5, 1)))
            if lane_id is None and not self._clear(lane.points[i], 8.0):
                continue
            path, ids = self._lane_path(lane.id, i, prefer=prefer)
            length, width = float(self.rng.uniform(3.9, 5.2)), float(self.rng.uniform(1.7, 2.1))
            color = tuple(int(c) for c in self.rng.integers(30, 230, 3))
            speed = cruise if cruise is not None else float(self.rng.uniform(*NPC_CRUISE))
            state = vehicle.VehicleState(float(path[0, 0]), float(path[0, 1]), float(lane.heading[i]), speed * 0.5)
            actor = Actor(self._next_id(), "vehicle", length, width, float(self.rng.uniform(1.4, 1.9)), state, color,
                          behaviour, path, ids, 0, speed,
                          params=vehicle.VehicleParams(length=length, width=width, wheelbase=0.6 * length))
            self.actors.append(actor)
            return actor
        return None

    def _sidewalk(self, road_id: int, side: float) -> np.ndarray:
        road = self.town.roads[road_id]
        return offset_polyline(road.centerline, side * (road.half_width + SIDEWALK_WIDTH / 2))

    def _spawn_walker(self) -> None:
        for _ in range(20):
            road = int(self.rng.integers(len(self.town.roads)))
            side = float(self.rng.choice([-1.0, 1.0]))
            walk = self._sidewalk(road, side)
            if len(walk) < 4:
                continue
            i = int(self.rng.integers(0, len(walk) - 1))
            if not self._clear(walk[i], 1.5):
                continue
            if self.rng.random() < 0.5:
                walk = walk[::-1]
                i = len(walk) - 1 - i
            d = walk[min(i + 1, len(walk) - 1)] - walk[i]
            state = vehicle.VehicleState(float(walk[i, 0]), float(walk[i, 1]), math.atan2(d[1], d[0]), 0.0)
            color = tuple(int(c) for c in self.rng.integers(20, 240, 3))
            self.actors.append(Actor(self._next_id(), "pedestrian", 0.5, 0.5, float(self.rng.uniform(1.5, 1.9)),
                                     state, color, "walker", walk, None, i, float(self.rng.uniform(1.0, 1.6)),
                                     road=road, side=side))
            return

    def _spawn_parked(self) -> None:
        """Parked cars on the road shoulder and props on the sidewalks, about one per 25 m."""
        for road in self.town.roads:
            for side in (-1.0, 1.0):
                line = road.centerline
                for i in range(12, len(line) - 12, 25):  # clear of junction mouths
                    r = self.rng.random()
                    if r > 0.45:
                        continue
                    d = line[i + 1] - line[i]
                    yaw = math.atan2(d[1], d[0])
                    normal = np.array([d[1], -d[0]]) / np.linalg.norm(d) * side
                    parked = r < 0.3
                    offset = road.half_width + (1.1 if parked else SIDEWALK_WIDTH + 0.6)
                    xy = line[i] + normal * offset
                    if not self._clear(xy, 5.0 if parked else 1.0):
                        continue
                    state = vehicle.VehicleState(float(xy[0]), float(xy[1]), yaw)
                    if parked:
                        color = tuple(int(c) for c in self.rng.integers(30, 230, 3))
                        self.actors.append(Actor(self._next_id(), "static", 4.5, 1.9, 1.5, state, color, "parked"))
                    else:
                        self.actors.append(Actor(self._next_id(), "static", 0.8, 0.8, 1.0, state, (90, 90, 100),
                                                 "prop"))

    def _route_index_at(self, distance: float) -> int:
        s = self.route.s
        return int(min(np.searchsorted(s, distance), len(s) - 1))

    def _spawn_scenario(self, name: str, distance: float) -> None:
        """Place a scenario's actors `distance` m along the route (junction scenarios at the
        first fitting junction), outside junctions; the broken-down car OBSTACLE_CLEAR m from
        either end of its lane. A route with no place for it goes without. At a junction's
        mouth the queue of NPCs behind that car reached back into the junction, and the
        expert's lane change round it began inside the junction and met its corner's pole
        (`longest36` routes 6 and 10, session 51)."""
        after, before = OBSTACLE_CLEAR if name == "obstacle" else (0.0, 0.0)
        i = self._route_index_at(distance)
        while i < len(self.route.points) - 1 and not self._lane_room(i, after, before):
            i += 1
        if not self._lane_room(i, after, before):
            return
        lane_id = int(self.route.lanes[i])
        lane = self.town.lanes[lane_id]
        j = int(np.argmin(np.linalg.norm(lane.points - self.route.points[i], axis=1)))
        p, h = lane.points[j], float(lane.heading[j])
        right = np.array([math.sin(h), -math.cos(h)])
        road = self.town.roads[lane.road]
        kerb = road.half_width - (lane.lane_index + 0.5) * LANE_WIDTH  # lane centre to the right road edge
        if name == "slow_lead":
            self._spawn_npc(lane_id, j, "slow_lead", cruise=2.0)
        elif name == "obstacle":  # a broken-down car in the lane where there is another, else at its edge
            xy = p if lane.neighbors else p + right * (kerb + 1.9 / 2 + 0.05)
            self.actors.append(Actor(self._next_id(), "static", 4.5, 1.9, 1.5, vehicle.VehicleState(*xy, h),
                                     (230, 120, 0), "obstacle"))
        elif name == "pedestrian_step_out":
            car_xy = p + right * (kerb + 1.1)
            self.actors.append(Actor(self._next_id(), "static", 4.5, 1.9, 1.5,
                                     vehicle.VehicleState(*car_xy, h), (120, 30, 30), "parked"))
            start = car_xy + heading_vector(h) * 3.0
            walk = np.array([start + right * 2.0, start, start - right * (2 * road.half_width + 3.0)])
            walker = Actor(self._next_id(), "pedestrian", 0.5, 0.5, 1.7,
                           vehicle.VehicleState(*walk[0], math.atan2(-right[1], -right[0])), (200, 160, 40),
                           "pedestrian_step_out", walk, None, 0, 1.8)
            self.actors.append(walker)
            self._wait(walker, 18.0)
        elif name == "cut_in":
            self._spawn_cut_in(i)
        else:
            self._spawn_at_junction(name)

    def _lane_room(self, i: int, after: float, before: float) -> bool:
        """Whether route point `i` lies on a road lane (not a junction's connector), at least
        `after` m from that lane's start and `before` m from its end."""
        lane = self.town.lanes[int(self.route.lanes[i])]
        j = int(np.argmin(np.linalg.norm(lane.points - self.route.points[i], axis=1)))
        return not lane.is_connector and lane.s[j] >= after and lane.length - lane.s[j] >= before

    def _spawn_cut_in(self, i: int) -> None:
        """An NPC in the next lane, faster than the ego, that starts once the ego has drawn level
        with it, overtakes and cuts into its lane ahead of it. Started by distance alone (25 m)
        it started 25 m ahead of the ego, pulled away, and cut in nowhere near it."""
        for k in range(i, len(self.route.points)):
            lane = self.town.lanes[int(self.route.lanes[k])]
            j = int(np.argmin(np.linalg.norm(lane.points - self.route.points[k], axis=1)))
            if lane.neighbors and not lane.is_connector and lane.length - lane.s[j] > 40 and j >= 12:
                other = self.town.lanes[lane.neighbors[0]]
                a = self._spawn_npc(other.id, j - 12, "cut_in", cruise=7.5)
                if a is not None:
                    self._wait(a, 25.0, 0.0)
                return

    def _spawn_at_junction(self, name: str) -> None:
        """red_light_runner: crossing traffic that ignores its red light; unprotected_left:
        oncoming traffic at the route's first left turn. Both go straight on."""
        turns = {"red_light_runner": None, "unprotected_left": "left"}[name]
        for k in np.nonzero(self.route.in_junction)[0]:
            conn = self.town.lanes[int(self.route.lanes[k])]
            if turns is not None and conn.turn != turns or k == 0:
                continue
            before = self.town.lanes[int(self.route.lanes[k - 1])]
            want = math.pi / 2 if name == "red_light_runner" else math.pi
            candidates = [ln for ln in self.town.lanes if not ln.is_connector and ln.end_junction == conn.start_junction
                          and ln.road != before.road]
            if not candidates:
                return
            diff = [abs(abs(wrap_angle(ln.heading[-1] - before.heading[-1])) - want)
                    for ln in candidates]
            src = candidates[int(np.argmin(diff))]
            a = self._spawn_npc(src.id, max(len(src.points) - 25, 0), name, cruise=7.0, prefer="straight")
            if a is not None:
                self._wait(a, 45.0)
            return

    @staticmethod
    def _wait(a: Actor, trigger: float, ahead: float = math.inf) -> None:
        """Hold scenario actor `a` standing where it is until the ego comes within `trigger` m
        and at most `ahead` m ahead of the ego (its frame), or has stood within `trigger` m
        for EGO_PATIENCE s; it then sets off at the speed it has now (`_start`). Its reported
        speed while it waits is 0: it used to keep the speed it was placed with, 3.5-3.75 m/s
        standing, and the expert braked for its forecast. Standing, it is in the way: a
        `cut_in` NPC waiting at a junction's mouth stood by the path of the expert turning in,
        which stood for it short of drawing level (`longest36` routes 22, 24 and 29, session 51)."""
        a.trigger, a.trigger_ahead, a.active = trigger, ahead, False
        a.launch_speed, a.state = a.state.speed, replace(a.state, speed=0.0)

    @staticmethod
    def _start(a: Actor) -> None:
        a.active, a.state = True, replace(a.state, speed=a.launch_speed)

    # --- stepping --------------------------------------------------------------------
    def step(self, steer: float, throttle: float, brake: float) -> StepReport:
        old = self.ego.position
        self.ego = vehicle.step(self.ego, steer, throttle, brake, self.ego_params)
        self.time += vehicle.DT
        self.step_count += 1
        self._snapshot()
        self._ego_stood = self._ego_stood + vehicle.DT if self.ego.speed < NPC_STANDING else 0.0
        for i, actor in enumerate(self.actors):
            if not actor.active:
                near = np.hypot(*(actor.state.position - self.ego.position)) < actor.trigger
                level = self.to_ego(actor.state.position)[0, 0] <= actor.trigger_ahead
                if near and (level or self._ego_stood >= EGO_PATIENCE):
                    self._start(actor)
                continue
            if actor.kind == "vehicle":
                self._drive_npc(actor, i)
            elif actor.kind == "pedestrian":
                self._walk(actor)
        ego_box = self.ego.box(self.ego_params)
        collisions = []
        if self.actors:
            hit = boxes_overlap(ego_box[None], np.array([a.box_row for a in self.actors]))[0]
            collisions = [(a.id, a.kind) for a, h in zip(self.actors, hit) if h]
        near = np.nonzero(np.abs(self._poles[:, :2] - self.ego.position).max(1) < self.ego_params.length)[0]
        if len(near):
            hit = boxes_overlap(ego_box[None], self._poles[near])[0]
            collisions += [(-1 - int(i), "static") for i in near[hit]]
        red, stop_zone, in_lanes = self._ego_traffic_rules()
        return StepReport(self.time, (self.ego.x, self.ego.y), self.ego.speed,
                          float(np.hypot(*(self.ego.position - old))), collisions, red, stop_zone, in_lanes)

    def _snapshot(self) -> None:
        """Positions, sizes, speeds and headings of all actors, the ego last, as arrays, so each
        NPC's look-ahead is one vectorised query instead of a loop over the others."""
        self._pos = np.array([(a.state.x, a.state.y) for a in self.actors] + [(self.ego.x, self.ego.y)])
        self._yaw = np.array([a.state.yaw for a in self.actors] + [self.ego.yaw])
        self._speed = np.array([a.state.speed for a in self.actors] + [self.ego.speed])
        self._width = np.array([a.width for a in self.actors] + [self.ego_params.width])
        self._length = np.array([a.length for a in self.actors] + [self.ego_params.length])
        self._vehicle = np.array([a.kind == "vehicle" for a in self.actors] + [True])
        self._blocking = np.array([a.kind != "static" or a.behaviour == "obstacle" for a in self.actors] + [True])
        self._ids = np.array([a.id for a in self.actors] + [0])

    def _ego_traffic_rules(self):
        """Red lights run this step, the stop zone the ego is in, and whether it is in its lanes."""
        light = self._red_light_test.step(self.town, (self.ego.x, self.ego.y, self.ego.yaw), self.ego_params.length,
                                          self.time)
        red = [] if light is None else [light]
        hit = self.town.locate(self.ego.position, self.ego.yaw)
        junction = self.town.in_junction(self.ego.position)
        stop_zone = None
        if hit is not None:
            lane = self.town.lanes[hit[0]]
            if not lane.is_connector and abs(hit[2]) < LANE_WIDTH:
                jn = self.town.junctions[lane.end_junction]
                if jn.control == "stop" and lane.length - lane.s[hit[1]] < STOP_ZONE:
                    stop_zone = lane.id
        if junction is not None:
            return red, stop_zone, True
        near = self.town.locate(self.ego.position)  # nearest lane whatever its direction
        on_road = near is not None and abs(near[2]) <= LANE_WIDTH / 2 + 0.3
        lane_heading = self.town.lanes[near[0]].heading[near[1]] if near is not None else self.ego.yaw
        against = abs(wrap_angle(lane_heading - self.ego.yaw)) > math.pi / 2
        wrong_way = on_road and abs(near[2]) <= LANE_WIDTH / 2 and against
        return red, stop_zone, on_road and not wrong_way

    # --- NPC behaviour -----------------------------------------------------------------
    def _drive_npc(self, a: Actor, i: int) -> None:
        if a.behaviour == "cut_in" and not a.crossing:
            self._maybe_cut_in(a)
        path = a.path
        pos = a.state.position
        a.progress = advance_along(path, a.progress, pos)
        if a.stopped_at and self.town.lanes[int(a.path_lanes[a.progress])].is_connector:
            a.stopped_at.clear()  # through the junction: the next visit to that sign stops again
        if a.progress >= len(path) - 12:  # extend the path before it runs out
            lane = int(a.path_lanes[-1])
            more, ids = self._lane_path(lane, len(self.town.lanes[lane].points) - 1)
            a.path = path = np.vstack([path[a.progress:], more[1:]])
            a.path_lanes = np.concatenate([a.path_lanes[a.progress:], ids[1:]])
            a.progress = 0
        look = max(4.0, 0.9 * a.state.speed)
        target = path[min(a.progress + int(look), len(path) - 1)]
        d = target - pos
        alpha = math.atan2(d[1], d[0]) - a.state.yaw
        alpha = wrap_angle(alpha)
        params = a.params
        wheel = math.atan2(2 * params.wheelbase * math.sin(alpha), max(np.hypot(*d), 1e-3))
        steer = min(max(wheel / params.max_steer, -1.0), 1.0)
        far = math.hypot(pos[0] - self.ego.x, pos[1] - self.ego.y) > LOD_DISTANCE
        if not far or (self.step_count + a.id) % LOD_EVERY == 0 or a.accel_cmd is None:
            a.accel_cmd = self._idm(a, i)
            self._unstick(a)
        accel = a.accel_cmd
        throttle = min(max(accel / params.max_accel, 0.0), 1.0)
        brake = min(max(-accel / params.max_brake, 0.0), 1.0)
        a.state = vehicle.step(a.state, steer, throttle, brake, params)

    def _unstick(self, a: Actor) -> None:
        """What NPC `a` does when it stands for what will not move. For a waiting scenario actor
        (`_wait`), with `a` inside a junction's area: start it, else the junction stays shut. A
        `cut_in` NPC placed in the lane beside the route just past a junction waited for the
        ego, an NPC turning into that lane stood behind it in the junction, the cross traffic
        waited for that NPC, and the ego waited behind the cross traffic until the route was
        declared blocked (`longest36` routes 1 and 25, the expert, session 51). For the
        `obstacle` (a broken-down car in a lane with another beside it): change into that lane
        beside it, unless the ego comes by there within PULL_OUT_GAP m. NPCs used to queue
        behind it for good, and on `longest36` route 6 the queue reached back into a junction
        the route turns through."""
        if a.blocker is None or a.blocker <= 0 or a.state.speed >= NPC_STANDING:
            return
        other = next(x for x in self.actors if x.id == a.blocker)
        if not other.active and self.town.in_junction(a.state.position) is not None:
            self._start(other)
        elif other.behaviour == "obstacle":
            hit = self.town.locate(other.state.position, other.state.yaw)
            lane = None if hit is None else self.town.lanes[hit[0]]
            if lane is None or not lane.neighbors:
                return
            beside = self.town.lanes[lane.neighbors[0]]
            j = int(np.argmin(np.linalg.norm(beside.points - other.state.position, axis=1)))
            join = max(j - int(other.length / 2), 0)  # level with its rear
            ego = to_frame(self.ego.position[None], *beside.points[join], float(beside.heading[join]))[0]
            if -PULL_OUT_GAP < ego[0] < other.length and abs(ego[1]) < LANE_WIDTH / 2:
                return  # the ego comes by in that lane: let it pass
            self._change_lane(a, beside.id, join)

    def _change_lane(self, a: Actor, lane_id: int, join: int) -> None:
        """Re-path NPC `a` straight from where it is to point `join` of lane `lane_id` (1 m
        apart), and on along a random lane path from there."""
        lane = self.town.lanes[lane_id]
        rest, ids = self._lane_path(lane_id, join)
        blend = np.linspace(a.state.position, lane.points[join],
                            max(int(np.hypot(*(lane.points[join] - a.state.position))), 2), endpoint=False)
        a.path = np.vstack([blend, rest])
        a.path_lanes = np.concatenate([np.full(len(blend), lane_id), ids])
        a.progress = 0

    def _maybe_cut_in(self, a: Actor) -> None:
        """Once 4-10 m ahead of the ego in the lane beside it (a lateral gap of 0.5-1.5 lane
        widths), driving within CUT_IN_HEADING of the ego's heading, swerve into the ego's lane
        over 10 m (`crossing` marks it done). Without the lane and heading test an NPC that had
        driven on into other roads cut in from anywhere: on `long10` route 9 it came the other
        way 12 m to the side and turned 140 degrees across into the expert (session 24)."""
        ahead, side = self.to_ego(a.state.position)[0]
        beside = 0.5 * LANE_WIDTH < abs(side) < 1.5 * LANE_WIDTH
        if not 4.0 < ahead < 10.0 or not beside or abs(wrap_angle(a.state.yaw - self.ego.yaw)) > CUT_IN_HEADING:
            return
        hit = self.town.locate(self.ego.position, self.ego.yaw)
        if hit is None:
            return
        lane = self.town.lanes[hit[0]]
        j = int(np.argmin(np.linalg.norm(lane.points - a.state.position, axis=1)))
        self._change_lane(a, lane.id, min(j + 10, len(lane.points) - 1))
        a.crossing = True

    def _idm(self, a: Actor, i: int, headway: float = 1.2, s0: float = 2.5, a_max: float = 2.0,
             b: float = 3.0) -> float:
        v, v0 = a.state.speed, max(a.cruise, 0.1)
        gap, lead_v = self._gap_ahead(a, i)
        free = a_max * (1 - (v / v0) ** 4)
        if gap is None:
            return free if a.cruise > 0 else -b
        s_star = s0 + v * headway + v * (v - lead_v) / (2 * math.sqrt(a_max * b))
        return free - a_max * (max(s_star, s0) / max(gap, 0.1)) ** 2

    def _gap_ahead(self, a: Actor, i: int):
        """Distance (m, bumper to obstacle) and speed of the nearest thing in the NPC's path
        within 40 m: an actor, the ego, or a stop line it must stop at. Two NPCs blocking each
        other (a junction standoff) resolve by id: the lower one goes.

        A path point blocks where the NPC's body there (half its width round the point, and
        GAP_MARGIN) would touch an actor's box. A disc of the two widths round each actor's
        centre (about 2.2 m for two cars) missed a car's corners, 2.5 m from its centre: on
        `long10` route 9 the `cut_in` NPC drove into the rear corner of the ego standing at
        a red light (session 18). The standing ego gets no GAP_MARGIN, only its box: it may be
        standing for the NPC. On `long10` route 5, repetition 2 (session 32), an NPC turning
        in a junction, its path 1.18 m from the box of the expert standing behind it, waited
        for the ego and the ego for it until the route was blocked."""
        ahead = a.path[a.progress:a.progress + 40]
        if len(ahead) < 2:
            return None, 0.0
        s = arc_length(ahead)
        best, best_v = None, 0.0
        near = self._blocking & (np.linalg.norm(self._pos - a.state.position, axis=1) < 45)
        near[i] = False  # parked cars and props stand off the lanes: only movers and obstacles block
        idx = np.nonzero(near)[0]
        a.blocker = None
        if len(idx):
            standing_ego = (idx == len(self.actors)) & (self._speed[idx] <= NPC_STANDING)
            inside = self._box_gap(ahead, idx) < a.width / 2 + np.where(standing_ego, 0.0, GAP_MARGIN)  # (K, M)
            inside[0] = False
            rows = np.nonzero(inside.any(1))[0]
            if len(rows):
                k = int(rows[0])
                m = int(idx[np.argmax(inside[k])])
                other = self.actors[m] if m < len(self.actors) else None
                if other is not None and other.blocker == a.id and a.id < other.id and a.state.speed < 0.5:
                    return self._stop_line_ahead(a, ahead, s), 0.0
                a.blocker = int(self._ids[m])
                best = max(s[k] - a.length / 2, 0.0)
                best_v = float(self._speed[m])
        stop = self._stop_line_ahead(a, ahead, s)
        if stop is not None and (best is None or stop < best):
            best, best_v = stop, 0.0
        return best, best_v

    def _box_gap(self, points: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """(K, M) m: how far each of `points` (K, 2) lies outside the box of each actor in
        `idx` (M,) (`geometry.point_box_gap`)."""
        boxes = np.column_stack([self._pos[idx], self._yaw[idx], self._length[idx], self._width[idx]])
        return point_box_gap(points, boxes).T

    def _stop_line_ahead(self, a: Actor, ahead: np.ndarray, s: np.ndarray):
        """Distance to the end of the current lane when its junction says stop."""
        lanes = a.path_lanes[a.progress:a.progress + len(ahead)]
        for k in range(1, len(lanes)):
            if lanes[k] != lanes[k - 1]:
                lane = self.town.lanes[int(lanes[k - 1])]
                if lane.is_connector:
                    return None
                jn = self.town.junctions[lane.end_junction]
                dist = s[k] - a.length / 2 - STOP_LINE_SETBACK
                if a.behaviour == "red_light_runner":
                    return None
                if self._cross_traffic_inside(jn, a, float(self.town.lanes[int(lanes[k])].heading[0])):
                    return max(dist, 0.0)
                if jn.control == "lights":
                    state = jn.light_state(lane.road, self.time)
                    brake_dist = a.state.speed ** 2 / (2 * 3.0)
                    if state == "red" or state == "yellow" and dist > brake_dist:
                        return max(dist, 0.0)
                elif jn.control == "stop" and lane.id not in a.stopped_at:
                    if a.state.speed < NPC_STANDING and dist < 3.0:
                        if a.wait_until == 0.0:
                            a.wait_until = self.time + 1.0
                        if self.time >= a.wait_until:
                            a.stopped_at.add(lane.id)
                            a.wait_until = 0.0
                            return None
                    return max(dist, 0.0)
                return None
        return None

    def _cross_traffic_inside(self, jn, a: Actor, heading: float) -> bool:
        """Whether a vehicle (or the ego) inside junction `jn` moves across `heading`: then
        `a` waits at the junction's mouth instead of entering, which keeps junctions clear."""
        inside = self._vehicle & (np.linalg.norm(self._pos - jn.center, axis=1) < jn.radius)
        inside &= self._ids != a.id
        diff = np.abs(wrap_angle(self._yaw[inside] - heading))
        return bool((diff > math.radians(30)).any())

    def _walk(self, a: Actor) -> None:
        path = a.path
        if a.progress >= len(path) - 1:
            if a.behaviour != "walker":
                a.state.speed = 0.0
                return
            if not self._next_leg(a):
                a.state.speed = 0.0  # waiting at the kerb
                return
            path = a.path
        target = path[a.progress + 1]
        d = target - a.state.position
        dist = float(np.hypot(*d))
        step = min(a.cruise * vehicle.DT, dist)
        heading = math.atan2(d[1], d[0])
        position = a.state.position + step * heading_vector(heading)
        blockers = self._walked_into(a, position)
        if len(blockers):
            leg = target - path[a.progress]
            if (a.state.position - target) @ leg >= -step * np.hypot(*leg):
                a.progress += 1  # within a step of level with its way point, which the margin may keep it from
                return
            position = self._step_round(a, heading, step, blockers)
            if position is None:
                a.state = vehicle.VehicleState(a.state.x, a.state.y, heading, 0.0)
                return
            d = position - a.state.position
            a.state = vehicle.VehicleState(float(position[0]), float(position[1]), math.atan2(d[1], d[0]), a.cruise)
            return
        if step == dist:
            a.progress += 1
        a.state = vehicle.VehicleState(float(position[0]), float(position[1]), heading, a.cruise)

    def _walked_into(self, a: Actor, position: np.ndarray) -> np.ndarray:
        """The vehicles (rows of the actor arrays, the ego's last) that a step of the walker to
        `position` (2,) would take it closer to, where it is within WALKER_MARGIN of their box
        there (a moving vehicle's, or the ego's), or into the box of a standing NPC. A walker
        does not walk into a car's side (it steps round a standing one, `_step_round`, or
        waits): one that began to cross beside the ego standing at a stop sign walked on into
        the ego as it drove off (`long10` routes 1 and 5, sessions 17 and 18). Without the
        margin behind and ahead of it, walkers rounding the standing ego grazed its rear, or
        passed its front corner at 0.00 m (`long10` route 0, repetition 3, session 44); and a
        step whose box (turned the way it steps) would touch the ego's is into it, as touching
        is a collision. A step within the margin that takes the walker no closer is free, so a
        walker the ego stops beside is never held there. A standing NPC gets no margin, because
        it may be standing for the walker: on `long10` route 0 (session 21) a walker 0.1 m
        before an NPC's front corner waited for the NPC, the NPC for the walker, and both stood
        for good. A car can still drive into a walker."""
        idx = np.nonzero(self._vehicle)[0]
        gaps = self._box_gap(np.stack([a.state.position, position]), idx) - a.width / 2
        ego = idx == len(self.actors)
        moving = self._speed[idx] > NPC_STANDING
        margin = np.where(moving | ego, WALKER_MARGIN, 0.0)
        touches_ego = ego & (gaps[1] < a.width / 2)  # a box turned any way reaches the ego's only from here
        if touches_ego.any():
            d = position - a.state.position
            turned = np.array([[*position, math.atan2(d[1], d[0]), a.length, a.width]])  # its box there
            touches_ego &= boxes_overlap(turned, self.ego.box(self.ego_params)[None])[0, 0]
        return idx[((gaps[1] < margin) & (gaps[1] < gaps[0])) | touches_ego]

    def _step_round(self, a: Actor, heading: float, step: float, blockers: np.ndarray) -> np.ndarray | None:
        """Where (2,) a walker whose step of `step` m along `heading` (rad) runs into the
        standing vehicles `blockers` (rows) steps instead: round the nearer end of the nearest
        one's box (the ego's rear, unless the walker is ahead of its front, where it steps
        away from it), by the least turn off its way (`DETOUR`) towards that end that walks
        into no vehicle; the same end every step until it is past. None where a moving
        vehicle is among `blockers`, or no turn is clear: then it waits. On `long10`
        route 5, repetition 2 (session 33), an NPC that had driven off at green stood with its
        nose on the crosswalk for two walkers crossing there, and they, whose way ran through
        its nose, stood for it until the route was blocked. From beside it, the ego is walked
        round by its rear only: a walker stepping out round its front as it drove off would be
        the ego's collision. Not walked round at all, two walkers whose way ran through the
        front of the ego, which stood 1.9 m past the line on the crosswalk, waited at its front
        corners, and the ego for them, until the route was blocked (`long10` route 0,
        repetition 3, session 44)."""
        if (self._speed[blockers] > NPC_STANDING).any():
            return None
        m = blockers[np.argmin(self._box_gap(a.state.position[None], blockers)[0])]
        forward = heading_vector(float(self._yaw[m]))
        front = self.ego_params.length / 2 if m == len(self.actors) else 0.0  # the ego's: from ahead of it only
        end = forward if (a.state.position - self._pos[m]) @ forward >= front else -forward
        way = heading_vector(heading)
        side = 1.0 if way[0] * end[1] - way[1] * end[0] >= 0 else -1.0  # the turn towards `end`
        for turn in DETOUR:
            position = a.state.position + step * heading_vector(heading + side * turn)
            if not len(self._walked_into(a, position)):
                return position
        return None

    def _next_leg(self, a: Actor) -> bool:
        """At a sidewalk's end: cross at the crosswalk (half the time, when no vehicle is
        within 12 m of it), or turn back. After a crossing, walk the far sidewalk away from
        the junction. False while waiting to cross."""
        if a.crossing:
            walk = self._sidewalk(a.road, a.side)
            start = int(np.argmin(np.linalg.norm(walk - a.state.position, axis=1)))
            a.path = walk if start < len(walk) / 2 else walk[::-1]
            a.progress, a.crossing = int(np.argmin(np.linalg.norm(a.path - a.state.position, axis=1))), False
            return True
        if a.wait_until == 0.0:
            a.wait_until = -1.0 if self.rng.random() < 0.5 else 1.0  # -1: will cross
        if a.wait_until > 0:
            a.path, a.progress, a.wait_until = a.path[::-1], 0, 0.0
            return True
        road = self.town.roads[a.road]
        back = a.path[max(len(a.path) - 3, 0)]  # the crosswalk lies ~2 m before the road's end
        other = offset_polyline(road.centerline, -a.side * (road.half_width + SIDEWALK_WIDTH / 2))
        target = other[int(np.argmin(np.linalg.norm(other - back, axis=1)))]
        middle = (back + target) / 2
        movers = self._vehicle & (self._speed > 1.0)
        if (np.linalg.norm(self._pos[movers] - middle, axis=1) < 12.0).any():
            return False
        a.path, a.progress, a.side, a.crossing, a.wait_until = np.array([a.state.position, back, target]), 0, -a.side, \
            True, 0.0
        return True

    # --- truth -------------------------------------------------------------------------
    def actor_arrays(self):
        """Boxes (N, 5), kinds (N,), velocities (N, 2), ids (N,) of all actors in the world frame."""
        if not self.actors:
            return np.zeros((0, 5)), np.array([], dtype=object), np.zeros((0, 2)), np.zeros(0, int)
        return (np.array([a.box_row for a in self.actors]), np.array([a.kind for a in self.actors], dtype=object),
                np.array([a.velocity_row for a in self.actors]), np.array([a.id for a in self.actors]))

    def to_ego(self, xy: np.ndarray) -> np.ndarray:
        """World points (N, 2) -> ego frame (x forward, y left)."""
        return to_frame(xy, self.ego.x, self.ego.y, self.ego.yaw)
