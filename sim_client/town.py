"""Towns: a road network generated from a seed, with lanes, junctions and their control.

A town is a jittered grid of junctions joined by straight or curved roads of one or two
lanes each way (right-hand traffic), with some roads removed so that junctions come as
crossroads, T-junctions and bends. Junctions of three or more roads carry phased traffic
lights or all-way stop signs. Everything is in the world frame (x east, y north, metres).

Lanes are polylines sampled every ~1 m. A road lane runs between two junctions; a
connector lane crosses a junction from an incoming to an outgoing lane and carries the
turn it makes ('left', 'right', 'straight'). `Town.shortest_path` routes over lanes.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np

from m2da.geometry import heading_vector, wrap_angle

LANE_WIDTH = 3.5
SIDEWALK_WIDTH = 2.5
STOP_LINE_SETBACK = 4.0  # m from a road's end to its stop line; the crosswalk lies in between
STOP_ZONE = 10.0  # m before a stop-sign junction in which the ego must come to a stop
GRID_CELL = 10.0  # m, cells of the lane-point index that `locate` searches
LANE_CHANGE_COST = 10.0  # metres a lane change counts for in routing
LIGHT_PHASES = (("green", 10.0), ("yellow", 3.0), ("red", 1.0))  # then the other group's turn


@dataclass(frozen=True)
class TownParams:
    """Shape of a generated town: grid size, block lengths (m), and how often roads are
    dropped, curved or given two lanes each way, and junctions given lights."""

    columns: int = 5
    rows: int = 5
    block_min: float = 45.0
    block_max: float = 90.0
    jitter: float = 4.0
    drop_road: float = 0.15
    curve_road: float = 0.25
    two_lanes: float = 0.35
    lights: float = 0.6

    def __post_init__(self):
        if self.columns < 2 or self.rows < 2:
            raise ValueError(f"town grid {self.columns}x{self.rows}: expected at least 2x2")
        if not 20.0 <= self.block_min <= self.block_max:
            raise ValueError(f"block lengths [{self.block_min}, {self.block_max}] m: expected 20 <= min <= max")


@dataclass
class Lane:
    """points (N, 2); heading (N,) rad; s (N,) arc length m. road: the road's index, or -1
    for a junction connector; junction: the junction a connector crosses, or the one a road
    lane runs into (`end_junction`); turn: 'follow' on roads, else the connector's turn."""

    id: int
    points: np.ndarray
    road: int
    lane_index: int
    start_junction: int
    end_junction: int
    turn: str = "follow"
    successors: list[int] = field(default_factory=list)
    neighbors: list[int] = field(default_factory=list)
    heading: np.ndarray = field(init=False)
    s: np.ndarray = field(init=False)

    def __post_init__(self):
        d = np.diff(self.points, axis=0)
        self.heading = np.arctan2(d[:, 1], d[:, 0])
        self.heading = np.append(self.heading, self.heading[-1])
        self.s = arc_length(self.points)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @property
    def is_connector(self) -> bool:
        return self.road < 0

    def stop_line(self) -> tuple[np.ndarray, float]:
        """Where the lane's stop line crosses its centre, STOP_LINE_SETBACK m before its end
        (x, y m), and the lane's heading there (rad): the line runs square to it."""
        at = self.length - STOP_LINE_SETBACK
        point = np.array([np.interp(at, self.s, self.points[:, 0]), np.interp(at, self.s, self.points[:, 1])])
        return point, float(self.heading[min(int(np.searchsorted(self.s, at)), len(self.s) - 1)])


@dataclass
class Road:
    id: int
    junctions: tuple[int, int]
    centerline: np.ndarray  # (N, 2) from junction a's edge to junction b's
    lanes_each_way: int

    @property
    def half_width(self) -> float:
        return self.lanes_each_way * LANE_WIDTH


@dataclass
class Junction:
    """control: 'lights', 'stop' or 'none'; groups: for lights, the two phase groups of
    incoming road ids (roads facing each other share a group); offset: the cycle's start (s)."""

    id: int
    center: np.ndarray
    radius: float
    roads: list[int]
    control: str
    groups: tuple[tuple[int, ...], tuple[int, ...]] = ((), ())
    offset: float = 0.0

    def light_state(self, road: int, time: float) -> str:
        """State of the light facing traffic arriving from `road` at `time` (s)."""
        if self.control != "lights":
            return "none"
        half = sum(d for _, d in LIGHT_PHASES)
        t = (time + self.offset) % (2 * half)
        active = 0 if t < half else 1
        if road not in self.groups[active]:
            return "red"
        t %= half
        for state, duration in LIGHT_PHASES:
            if t < duration:
                return state
            t -= duration
        return "red"


class Town:
    """A generated town. Build with `Town.generate(seed, params)`."""

    def __init__(self, seed: int, params: TownParams, junctions: list[Junction], roads: list[Road],
                 lanes: list[Lane]):
        self.seed, self.params = seed, params
        self.junctions, self.roads, self.lanes = junctions, roads, lanes
        self._pts = np.concatenate([lane.points for lane in lanes])
        self._hdg = np.concatenate([lane.heading for lane in lanes])
        self._lane_of = np.concatenate([np.full(len(lane.points), lane.id) for lane in lanes])
        self._idx_of = np.concatenate([np.arange(len(lane.points)) for lane in lanes])
        cells = np.floor(self._pts / GRID_CELL).astype(int)
        self._grid: dict[tuple[int, int], np.ndarray] = {}
        order = np.lexsort((cells[:, 1], cells[:, 0]))
        keys, starts = np.unique(cells[order], axis=0, return_index=True)
        for key, chunk in zip(map(tuple, keys), np.split(order, starts[1:])):
            self._grid[key] = chunk

    @classmethod
    def generate(cls, seed: int, params: TownParams = TownParams()) -> Town:
        rng = np.random.default_rng(seed)
        xs = np.concatenate([[0.0], np.cumsum(rng.uniform(params.block_min, params.block_max, params.columns - 1))])
        ys = np.concatenate([[0.0], np.cumsum(rng.uniform(params.block_min, params.block_max, params.rows - 1))])
        nodes = {(i, j): np.array([xs[i], ys[j]]) + rng.uniform(-params.jitter, params.jitter, 2)
                 for i in range(params.columns) for j in range(params.rows)}
        edges = [((i, j), (i + 1, j)) for i in range(params.columns - 1) for j in range(params.rows)]
        edges += [((i, j), (i, j + 1)) for i in range(params.columns) for j in range(params.rows - 1)]
        edges = _drop_edges(edges, rng, params.drop_road)
        index = {key: k for k, key in enumerate(sorted(nodes))}
        lanes_each_way = {e: 2 if rng.random() < params.two_lanes else 1 for e in edges}
        curve = {e: rng.uniform(-0.15, 0.15) if rng.random() < params.curve_road else 0.0 for e in edges}

        junctions = []
        for key in sorted(nodes):
            incident = [e for e in edges if key in e]
            width = max(lanes_each_way[e] for e in incident) * LANE_WIDTH
            junctions.append(Junction(index[key], nodes[key], radius=width + 3.0, roads=[], control="none"))
        roads = []
        for k, (a, b) in enumerate(edges):
            ja, jb = junctions[index[a]], junctions[index[b]]
            line = _road_centerline(ja.center, jb.center, curve[(a, b)], ja.radius, jb.radius)
            roads.append(Road(k, (ja.id, jb.id), line, lanes_each_way[(a, b)]))
            ja.roads.append(k)
            jb.roads.append(k)
        for j in junctions:
            if len(j.roads) >= 3:
                j.control = "lights" if rng.random() < params.lights else "stop"
            if j.control == "lights":
                j.groups = _phase_groups(j, roads)
                j.offset = float(rng.uniform(0, 28.0))
        lanes = _build_lanes(roads, junctions)
        return cls(seed, params, junctions, roads, lanes)

    # --- queries -----------------------------------------------------------------
    def locate(self, xy, heading: float | None = None, max_heading_diff: float = math.pi / 2):
        """(lane id, point index, lateral offset m, left +) of the lane point nearest `xy`;
        with `heading`, only lanes within `max_heading_diff` of it count. None if none does.

        Searches the 3x3 index cells around `xy` first; a hit there within one cell size is
        the nearest of all, otherwise every point is searched."""
        xy = np.asarray(xy, dtype=float)
        cx, cy = (int(v) for v in np.floor(xy / GRID_CELL))
        near = [self._grid[(cx + i, cy + j)] for i in (-1, 0, 1) for j in (-1, 0, 1) if (cx + i, cy + j) in self._grid]
        if near:
            hit = self._nearest(xy, heading, max_heading_diff, np.concatenate(near))
            if hit is not None and hit[1] <= GRID_CELL:
                return hit[0]
        hit = self._nearest(xy, heading, max_heading_diff, np.arange(len(self._pts)))
        return None if hit is None else hit[0]

    def _nearest(self, xy, heading, max_heading_diff, cand):
        """((lane, index, lateral), distance) of the nearest candidate point, or None."""
        d = np.linalg.norm(self._pts[cand] - xy, axis=1)
        if heading is not None:
            diff = np.abs(wrap_angle(self._hdg[cand] - heading))
            d = np.where(diff <= max_heading_diff, d, np.inf)
        j = int(np.argmin(d))
        if not np.isfinite(d[j]):
            return None
        k = int(cand[j])
        lane, i = self.lanes[self._lane_of[k]], int(self._idx_of[k])
        h = lane.heading[i]
        rel = xy - lane.points[i]
        return (lane.id, i, float(-math.sin(h) * rel[0] + math.cos(h) * rel[1])), float(d[j])

    def in_junction(self, xy) -> int | None:
        """Id of the junction whose area holds `xy`, or None."""
        for j in self.junctions:
            if np.hypot(*(np.asarray(xy) - j.center)) <= j.radius:
                return j.id
        return None

    def shortest_path(self, start: int, goal: int) -> list[int]:
        """Lane ids from `start` to `goal` (both included), fewest metres; a step to a
        neighbor lane is a lane change. Raises if `goal` cannot be reached."""
        dist, prev, heap = {start: 0.0}, {}, [(0.0, start)]
        while heap:
            d, lane = heapq.heappop(heap)
            if lane == goal:
                path = [goal]
                while path[-1] != start:
                    path.append(prev[path[-1]])
                return path[::-1]
            if d > dist.get(lane, math.inf):
                continue
            here = self.lanes[lane]
            for nxt, cost in [(n, self.lanes[n].length) for n in here.successors] + \
                             [(n, LANE_CHANGE_COST) for n in here.neighbors]:
                nd = d + cost
                if nd < dist.get(nxt, math.inf):
                    dist[nxt], prev[nxt] = nd, lane
                    heapq.heappush(heap, (nd, nxt))
        raise ValueError(f"town {self.seed}: lane {goal} cannot be reached from lane {start}")

    def bounds(self) -> tuple[float, float, float, float]:
        lo, hi = self._pts.min(0), self._pts.max(0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _drop_edges(edges, rng, p):
    """Remove random edges while every node keeps two roads and the graph stays connected."""
    edges = list(edges)
    for e in [e for e in edges if rng.random() < p]:
        trial = [x for x in edges if x != e]
        degree = {}
        for a, b in trial:
            degree[a], degree[b] = degree.get(a, 0) + 1, degree.get(b, 0) + 1
        if degree.get(e[0], 0) >= 2 and degree.get(e[1], 0) >= 2 and _connected(trial):
            edges = trial
    return edges


def _connected(edges) -> bool:
    adj = {}
    for a, b in edges:
        adj.setdefault(a, []).append(b)
        adj.setdefault(b, []).append(a)
    start = next(iter(adj))
    seen, stack = {start}, [start]
    while stack:
        for n in adj[stack.pop()]:
            if n not in seen:
                seen.add(n)
                stack.append(n)
    return len(seen) == len(adj)


def _road_centerline(a, b, bulge, ra, rb, step=1.0):
    """Quadratic Bezier from a to b bowed sideways by `bulge` x length, trimmed by the two
    junction radii, resampled every `step` m."""
    d = b - a
    normal = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    ctrl = (a + b) / 2 + normal * bulge * np.linalg.norm(d)
    t = np.linspace(0, 1, 400)[:, None]
    curve = (1 - t) ** 2 * a + 2 * (1 - t) * t * ctrl + t ** 2 * b
    keep = (np.linalg.norm(curve - a, axis=1) > ra) & (np.linalg.norm(curve - b, axis=1) > rb)
    return _resample(curve[keep], step)


def arc_length(points: np.ndarray) -> np.ndarray:
    """(N,) cumulative distance along a polyline (N, 2), starting at 0."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def advance_along(points: np.ndarray, index: int, xy, window: int = 30) -> int:
    """Index of the point of `points` nearest `xy`, searched in the `window` points from
    `index` on: progress along a path that only moves forward."""
    ahead = points[index:index + window]
    return index + int(np.argmin(np.linalg.norm(ahead - np.asarray(xy), axis=1)))


def _resample(points, step=1.0):
    s = arc_length(points)
    n = max(int(round(s[-1] / step)), 1)
    t = np.linspace(0, s[-1], n + 1)
    return np.column_stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])])


def offset_polyline(points: np.ndarray, distance: float) -> np.ndarray:
    """Polyline shifted `distance` m to its right."""
    d = np.gradient(points, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return points + distance * np.column_stack([d[:, 1], -d[:, 0]])


def _phase_groups(j: Junction, roads: list[Road]):
    """Split a junction's roads in two phase groups by the axis they arrive along."""
    angles = {}
    for r in j.roads:
        line = roads[r].centerline
        end = line[0] if roads[r].junctions[0] == j.id else line[-1]
        angles[r] = math.atan2(end[1] - j.center[1], end[0] - j.center[0]) % math.pi
    first = min(angles.values())
    group_a = tuple(r for r, a in angles.items() if min(abs(a - first), math.pi - abs(a - first)) < math.pi / 4)
    return group_a, tuple(r for r in j.roads if r not in group_a)


def _build_lanes(roads: list[Road], junctions: list[Junction]) -> list[Lane]:
    lanes: list[Lane] = []
    incoming: dict[int, list[Lane]] = {j.id: [] for j in junctions}
    outgoing: dict[int, list[Lane]] = {j.id: [] for j in junctions}
    for road in roads:
        ja, jb = road.junctions
        for forward in (True, False):
            line = road.centerline if forward else road.centerline[::-1]
            start, end = (ja, jb) if forward else (jb, ja)
            group = []
            for k in range(road.lanes_each_way):
                lane = Lane(len(lanes), offset_polyline(line, (k + 0.5) * LANE_WIDTH), road.id, k, start, end)
                lanes.append(lane)
                group.append(lane)
                incoming[end].append(lane)
                outgoing[start].append(lane)
            for lane in group:
                lane.neighbors = [other.id for other in group if other is not lane]
    for j in junctions:
        for src in incoming[j.id]:
            options = [(dst, _turn(src.heading[-1], dst.heading[0])) for dst in outgoing[j.id]
                       if dst.road != src.road]  # no U-turns
            chosen = [(dst, turn) for dst, turn in options if _lane_rule(src, dst, turn, roads)]
            if not chosen:  # a bend, or a lane with no legal turn: keep to the same lane index
                n_dst = {dst.road: roads[dst.road].lanes_each_way for dst, _ in options}
                chosen = [(dst, turn) for dst, turn in options
                          if dst.lane_index == min(src.lane_index, n_dst[dst.road] - 1)]
            for dst, turn in chosen:
                points = _bezier(src.points[-1], src.heading[-1], dst.points[0], dst.heading[0])
                conn = Lane(len(lanes), points, -1, 0, j.id, j.id, turn=turn, successors=[dst.id])
                lanes.append(conn)
                src.successors.append(conn.id)
    return lanes


def _lane_rule(src: Lane, dst: Lane, turn: str, roads: list[Road]) -> bool:
    """Left turns from and into the inner lane, right turns from and into the outer one,
    straight on into the same lane (or the outer one of a narrower road)."""
    n_src, n_dst = roads[src.road].lanes_each_way, roads[dst.road].lanes_each_way
    if turn == "left":
        return src.lane_index == 0 and dst.lane_index == 0
    if turn == "right":
        return src.lane_index == n_src - 1 and dst.lane_index == n_dst - 1
    return dst.lane_index == min(src.lane_index, n_dst - 1)


def _turn(h_in: float, h_out: float) -> str:
    delta = wrap_angle(h_out - h_in)
    if abs(delta) < math.radians(35):
        return "straight"
    return "left" if delta > 0 else "right"


def _bezier(p0, h0, p3, h3, step=1.0):
    d0, d3 = heading_vector(h0), heading_vector(h3)
    reach = np.linalg.norm(p3 - p0) / 2.5
    p1, p2 = p0 + d0 * reach, p3 - d3 * reach
    t = np.linspace(0, 1, 100)[:, None]
    curve = (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t ** 2 * p2 + t ** 3 * p3
    return _resample(curve, step)
