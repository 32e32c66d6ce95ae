"""Routes: a lane path through a town as dense 1 m points, with commands and sparse nodes.

Commands follow CARLA's RoadOption: 'follow', 'left', 'right', 'straight', 'change_left',
'change_right'. The target point the model sees is the next sparse route node ahead
(every `NODE_SPACING` m and at every junction entry and exit), as in CARLA's GNSS route.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from .town import LANE_WIDTH, Town, arc_length

COMMANDS = ("follow", "left", "right", "straight", "change_left", "change_right")
NODE_SPACING = 40.0
CHANGE_LENGTH = 12.0  # m over which a lane change moves across


class RouteError(ValueError):
    """A route or route file is malformed; the message says where."""


@dataclass
class Route:
    """points (N, 2) every ~1 m; commands (N,) indices into COMMANDS; lanes (N,) lane id per
    point (the lane being left during a change); in_junction (N,) bool; nodes (K,) indices
    of the sparse route nodes into points."""

    route_id: str
    town_seed: int
    lane_ids: list[int]
    points: np.ndarray
    commands: np.ndarray
    lanes: np.ndarray
    in_junction: np.ndarray
    nodes: np.ndarray

    @cached_property
    def s(self) -> np.ndarray:
        """(N,) arc length of each point from the start, m."""
        return arc_length(self.points)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @cached_property
    def junction_entries(self) -> np.ndarray:
        """(J,) indices of the points where the route enters a junction, in route order."""
        return np.nonzero(np.diff(self.in_junction.astype(int)) == 1)[0] + 1

    @cached_property
    def approaches(self) -> np.ndarray:
        """(A,) indices of the points where the route meets a junction from a road, in route
        order: its junction entries, and its last point where the route ends on a road, whose
        lane runs into a junction there; that junction's light or sign holds the line before
        it (on `long10` route 9 the expert ran the light at the route's end, session 24)."""
        end = [] if self.in_junction[-1] else [len(self.s) - 1]
        return np.concatenate([self.junction_entries, end]).astype(int)

    def next_approach(self, index: int) -> int | None:
        """The index of the next of `approaches` from point `index` on; None while that point
        is in a junction, or with none ahead."""
        return self._next_of(self.approaches, index)

    def next_junction_entry(self, index: int) -> int | None:
        """The index of the point where the route next enters a junction after point `index`;
        None while that point is in one, or with none ahead."""
        return self._next_of(self.junction_entries, index)

    def _next_of(self, indices: np.ndarray, index: int) -> int | None:
        """The first of the sorted point `indices` (J,) at or after point `index`, outside a
        junction (an entry is the first point in one, so at `index` it is passed)."""
        if self.in_junction[index]:
            return None
        k = int(np.searchsorted(indices, index))
        return int(indices[k]) if k < len(indices) else None


def build_route(town: Town, lane_ids: list[int], route_id: str = "route") -> Route:
    """Dense route along consecutive lanes (each a successor or neighbor of the one before)."""
    if not lane_ids:
        raise RouteError(f"route {route_id!r}: no lanes")
    for lane in lane_ids:
        if not 0 <= lane < len(town.lanes):
            raise RouteError(f"route {route_id!r}: lane {lane} does not exist in town {town.seed}")
    pts, cmds, lanes, junction, node_at = [], [], [], [], []
    skip = 0  # points of the current lane already covered by a lane change
    for k, lid in enumerate(lane_ids):
        lane = town.lanes[lid]
        nxt = lane_ids[k + 1] if k + 1 < len(lane_ids) else None
        if nxt is not None and nxt not in lane.successors and nxt not in lane.neighbors:
            raise RouteError(f"route {route_id!r}: lane {nxt} does not follow lane {lid}")
        points = lane.points[skip:]
        cmd = COMMANDS.index(lane.turn) if lane.is_connector else 0
        if nxt is not None and nxt in lane.neighbors:
            other = town.lanes[nxt]
            mid = max(len(lane.points) // 2 - int(CHANGE_LENGTH // 2), skip)
            end = min(mid + int(CHANGE_LENGTH), len(other.points) - 1)
            side = _side(lane, other)
            points = np.vstack([lane.points[skip:mid],
                                np.linspace(lane.points[mid], other.points[end], end - mid, endpoint=False)])
            cmd_change = COMMANDS.index("change_left" if side > 0 else "change_right")
            n_before = mid - skip
            pts.append(points)
            cmds += [0] * n_before + [cmd_change] * (len(points) - n_before)
            lanes += [lid] * len(points)
            junction += [False] * len(points)
            node_at.append(sum(len(p) for p in pts[:-1]))
            skip = end
            continue
        pts.append(points)
        cmds += [cmd] * len(points)
        lanes += [lid] * len(points)
        junction += [lane.is_connector] * len(points)
        node_at.append(sum(len(p) for p in pts[:-1]))
        skip = 0
    points = np.vstack(pts)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-6])
    index_map = np.cumsum(keep) - 1
    points = points[keep]
    s = arc_length(points)
    nodes = set(index_map[np.asarray(node_at)].tolist()) | {len(points) - 1}
    nodes |= {int(np.searchsorted(s, d)) for d in np.arange(NODE_SPACING, s[-1], NODE_SPACING)}
    return Route(route_id, town.seed, list(lane_ids), points, np.asarray(cmds)[keep], np.asarray(lanes)[keep],
                 np.asarray(junction)[keep], np.array(sorted(n for n in nodes if n < len(points))))


def _side(lane, other) -> float:
    """> 0 when `other` lies to the left of `lane`."""
    h = lane.heading[0]
    d = other.points[0] - lane.points[0]
    return -np.sin(h) * d[0] + np.cos(h) * d[1]


def random_route(town: Town, rng: np.random.Generator, min_length: float, max_length: float,
                 route_id: str = "route", tries: int = 200) -> Route:
    """A route through random road lanes, chained by shortest paths until it is at least
    `min_length` m long; kept if it is at most `max_length` m."""
    road_lanes = [lane.id for lane in town.lanes if not lane.is_connector and lane.length > 2 * LANE_WIDTH]
    for _ in range(tries):
        path = [int(rng.choice(road_lanes))]
        length = 0.0
        while length < min_length:
            goal = int(rng.choice(road_lanes))
            if goal == path[-1]:
                continue
            path += town.shortest_path(path[-1], goal)[1:]
            length = build_route(town, path, route_id).length
        if length <= max_length:
            return build_route(town, path, route_id)
    raise RouteError(f"route {route_id!r}: no route of {min_length}-{max_length} m found in town {town.seed}")


# --- route files ---------------------------------------------------------------------

ROUTE_KEYS = {"route_id", "town", "lanes", "weather", "daylight", "density", "scenarios", "seed"}
FILE_KEYS = {"routes", "suite"}


def load_routes(path: str | Path) -> list[dict]:
    """A route file: {"routes": [{"route_id", "town": {"seed", "params"}, "lanes": [...],
    "weather", "daylight", "density", "scenarios", "seed"}, ...]}. Raises RouteError naming
    the route and field that is wrong."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise RouteError(f"route file {str(path)!r}: no such file") from None
    except json.JSONDecodeError as exc:
        raise RouteError(f"route file {str(path)!r}: not JSON ({exc})") from exc
    if not isinstance(data, dict) or not isinstance(data.get("routes"), list) or not data["routes"]:
        raise RouteError(f"route file {str(path)!r}: expected {{\"routes\": [...]}} with at least one route")
    if set(data) - FILE_KEYS:
        raise RouteError(f"route file {str(path)!r}: unknown keys {sorted(set(data) - FILE_KEYS)}")
    for i, spec in enumerate(data["routes"]):
        where = f"route file {str(path)!r}, route {i}"
        if not isinstance(spec, dict):
            raise RouteError(f"{where}: expected an object")
        missing, unknown = ROUTE_KEYS - set(spec), set(spec) - ROUTE_KEYS
        if missing or unknown:
            raise RouteError(f"{where}: missing {sorted(missing)}, unknown {sorted(unknown)}")
        if not isinstance(spec["lanes"], list) or not all(isinstance(x, int) for x in spec["lanes"]) \
                or len(spec["lanes"]) < 1:
            raise RouteError(f"{where} ({spec.get('route_id')!r}): lanes={spec['lanes']!r}: expected lane ids")
        if not isinstance(spec["town"], dict) or not isinstance(spec["town"].get("seed"), int):
            raise RouteError(f"{where}: town={spec['town']!r}: expected {{\"seed\": int, \"params\": {{...}}}}")
    return data["routes"]
