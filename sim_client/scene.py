"""What the sensors see: the town's ground polygons and the 3D bodies of a world at one step.

Ground: sidewalks, roads, junctions, lane markings, crosswalks and stop lines as flat
polygons (world x, y at z = 0), built once per town. Bodies: prisms (a footprint polygon
raised from z0 to z1) for vehicles, pedestrians, props, poles and light housings, plus
flat vertical panels for lit lamps and stop signs. Colours are RGB.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from m2da.geometry import box_corners, heading_vector, wrap_angle

from .town import LANE_WIDTH, SIDEWALK_WIDTH, STOP_LINE_SETBACK, Town, offset_polyline

ASPHALT, SIDEWALK, GRASS = (72, 72, 76), (150, 148, 140), (70, 105, 55)
WHITE, YELLOW = (225, 225, 220), (220, 180, 40)
LAMP = {"red": (255, 30, 20), "yellow": (255, 200, 0), "green": (40, 255, 90)}
LAMP_OFF = (35, 35, 35)
STOP_RED = (200, 20, 25)
SIGN_BACK = (150, 150, 155)  # a sign's bare metal back, seen by a car leaving the junction
POLE = (110, 110, 115)
POLE_CLEARANCE = LANE_WIDTH / 2 + 0.75  # m from a pole to a lane's centre: 0.75 m beyond its edge
POLE_SIZE = 0.15  # m: a light's or sign's pole, square
VISOR_DEG = 45.0  # a lamp's hood (0.3 m deep, round a 0.14 m lamp) hides it seen further off its axis


@dataclass
class Prism:
    footprint: np.ndarray  # (K, 2) counter-clockwise
    z0: float
    z1: float
    color: tuple[int, int, int]
    kind: str  # what the LiDAR reports it as: 'vehicle', 'pedestrian', 'static', 'pole'


@dataclass
class Panel:
    """A flat vertical polygon (K, 3) world points; emissive panels ignore the light."""

    points: np.ndarray
    color: tuple[int, int, int]
    emissive: bool = False


@dataclass
class TrafficLight:
    junction: int
    road: int
    position: np.ndarray  # pole foot (x, y)
    facing: float  # yaw the lamps face (towards arriving traffic)


@dataclass
class StopSign:
    junction: int
    road: int
    position: np.ndarray
    facing: float


class Ground:
    """Static ground polygons of a town, grouped by colour in drawing order."""

    def __init__(self, town: Town):
        layers: list[tuple[tuple[int, int, int], list[np.ndarray]]] = [(SIDEWALK, []), (ASPHALT, []), (ASPHALT, []),
                                                                       (WHITE, []), (YELLOW, [])]
        sidewalks, roads, junctions, white, yellow = (layer[1] for layer in layers)
        self.lights: list[TrafficLight] = []
        self.signs: list[StopSign] = []
        lanes = _LaneClearance(town)
        for road in town.roads:
            line, hw = road.centerline, road.half_width
            for a, b in ((hw, hw + SIDEWALK_WIDTH), (-hw - SIDEWALK_WIDTH, -hw)):
                sidewalks += _bands(line, a, b, chunk=6)
            roads += _bands(line, -hw, hw, chunk=6)
            white += _bands(line, hw - 0.3, hw - 0.15, chunk=6) + _bands(line, -hw + 0.15, -hw + 0.3, chunk=6)
            yellow += _bands(line, -0.2, -0.05, chunk=6) + _bands(line, 0.05, 0.2, chunk=6)
            if road.lanes_each_way == 2:
                for side in (-1, 1):
                    white += _bands(line, side * LANE_WIDTH - 0.07, side * LANE_WIDTH + 0.07, chunk=3, dashed=True)
            for end in (0, 1):
                jn = town.junctions[road.junctions[end]]
                pts = line if end == 1 else line[::-1]  # pts runs towards this junction
                white += _crosswalk(pts, hw)
                if jn.control != "none":
                    white.append(_stop_line(pts, hw))
                    h = math.atan2(*(pts[-1] - pts[-2])[::-1])
                    right = np.array([math.sin(h), -math.cos(h)])
                    if jn.control == "lights":  # far side of the junction, right of the arriving lanes
                        far = jn.center + heading_vector(h) * jn.radius * 0.8 + right * (hw + 1.0)
                        self.lights.append(TrafficLight(jn.id, road.id, lanes.clear(far, right), h + math.pi))
                    else:
                        near = pts[-1] - heading_vector(h) * STOP_LINE_SETBACK + right * (hw + 0.8)
                        self.signs.append(StopSign(jn.id, road.id, lanes.clear(near, right), h + math.pi))
        for jn in town.junctions:
            t = np.linspace(0, 2 * math.pi, 24, endpoint=False)
            junctions.append(jn.center + jn.radius * np.column_stack([np.cos(t), np.sin(t)]))
        self.layers = [(color, polys) for color, polys in layers if polys]

    @property
    def poles(self) -> np.ndarray:
        """Boxes (N, 5) [x, y, yaw, length, width] of the lights' poles, then the signs'."""
        return np.array([[*p.position, 0.0, POLE_SIZE, POLE_SIZE] for p in self.lights + self.signs]).reshape(-1, 5)


class _LaneClearance:
    """clear(point, away) -> the nearest point to `point`, on grid steps of 0.25 m no nearer the
    road than it (along `away`, a unit vector), at least POLE_CLEARANCE m from every lane's
    centre line, connectors included.

    A light's pole stood where the arriving road, carried on across the junction, would end:
    where the road beyond is wider, or bends, or a connector turns close by, that lay in a
    lane (41 of the 76 lights of the `long10` town within 2.5 m of a lane's centre, 15 within
    1.5 m). The expert drove through them; the learnt agent's LiDAR brake stood it in front of
    one for good (`long10` routes 0 and 1, the turns at (438, 503))."""

    STEP, REACH = 0.25, 8.0  # m
    CHUNK = 64  # candidates tried at once

    def __init__(self, town: Town):
        self.a = np.concatenate([lane.points[:-1] for lane in town.lanes])
        self.b = np.concatenate([lane.points[1:] for lane in town.lanes])
        # a segment within POLE_CLEARANCE of some candidate has an end within this of the point
        self.near_radius = (math.sqrt(2) * self.REACH + POLE_CLEARANCE
                            + float(np.linalg.norm(self.b - self.a, axis=1).max(initial=0.0)))
        k = np.arange(-self.REACH, self.REACH + 1e-9, self.STEP)
        across, along = np.meshgrid(k[k >= 0], k, indexing="ij")
        order = np.argsort(np.hypot(across, along).ravel(), kind="stable")
        self.grid = np.column_stack([across.ravel(), along.ravel()])[order]  # nearest first

    def distance(self, points: np.ndarray, near: np.ndarray | None = None) -> np.ndarray:
        """m from each of `points` (N, 2) to the nearest lane segment (of those in `near`)."""
        a, b = (self.a, self.b) if near is None else (self.a[near], self.b[near])
        ab, ap = b - a, points[:, None] - a
        t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
        return np.linalg.norm(ap - t[..., None] * ab, axis=-1).min(1)

    def clear(self, point: np.ndarray, away: np.ndarray) -> np.ndarray:
        along = np.array([-away[1], away[0]])
        candidates = point + self.grid[:, :1] * away + self.grid[:, 1:] * along
        near = np.minimum(np.linalg.norm(self.a - point, axis=1),
                          np.linalg.norm(self.b - point, axis=1)) <= self.near_radius
        for start in range(0, len(candidates), self.CHUNK):  # most poles are clear where they are
            free = np.nonzero(self.distance(candidates[start:start + self.CHUNK], near) >= POLE_CLEARANCE)[0]
            if len(free):
                return candidates[start + free[0]]
        raise ValueError(f"no place for a pole within {self.REACH} m of {point.round(1).tolist()} "
                         f"clear of the lanes by {POLE_CLEARANCE} m")


def _bands(line: np.ndarray, a: float, b: float, chunk: int, dashed: bool = False) -> list[np.ndarray]:
    """Quads covering lateral offsets a..b (metres to the right of the line), `chunk` points
    long; dashed: every other one."""
    left, right = offset_polyline(line, a), offset_polyline(line, b)
    quads = []
    for i in range(0, len(line) - 1, chunk * (2 if dashed else 1)):
        j = min(i + chunk, len(line) - 1)
        quads.append(np.vstack([left[i:j + 1], right[i:j + 1][::-1]]))
    return quads


def _stop_line(pts: np.ndarray, hw: float) -> np.ndarray:
    """A 0.4 m bar across the arriving lanes (right half), STOP_LINE_SETBACK m before the end."""
    end, prev = pts[-1], pts[-2]
    d = (end - prev) / np.linalg.norm(end - prev)
    right = np.array([d[1], -d[0]])
    a = end - d * (STOP_LINE_SETBACK + 0.4)
    return np.array([a, a + d * 0.4, a + d * 0.4 + right * hw, a + right * hw])


def _crosswalk(pts: np.ndarray, hw: float) -> list[np.ndarray]:
    """Zebra stripes across the road, from 0.5 to 3.5 m before its end."""
    end, prev = pts[-1], pts[-2]
    d = (end - prev) / np.linalg.norm(end - prev)
    right = np.array([d[1], -d[0]])
    stripes = []
    for off in np.arange(-hw + 0.4, hw - 0.3, 1.0):
        a = end - d * 3.5 + right * off
        stripes.append(np.array([a, a + d * 3.0, a + d * 3.0 + right * 0.5, a + right * 0.5]))
    return stripes


def bodies(world, radius: float = 95.0) -> tuple[list[Prism], list[Panel]]:
    """The 3D bodies within `radius` m of the ego at the world's current time: actors,
    light and sign poles, lamps.

    A stop sign is red on its face only: leaving a stop junction the car saw the red back of
    the sign for the traffic coming the other way.

    A lamp shows its colour only to a viewer within VISOR_DEG of the direction its light
    faces (seen from the ego, in plan), as a real light's hood does; beyond that it is dark.
    Without the hood a junction's cross-road lights, red while the ego's is green, face the
    ego's stop line at 50-60 degrees, and a model read their red as its own (`long10` route 1,
    the light at 675 m)."""
    prisms, panels = [], []
    ego = world.ego.position
    near = lambda xy: np.hypot(*(xy - ego)) < radius  # noqa: E731
    actors = [a for a in world.actors if near(a.state.position)]
    boxes, parts = [], []  # one row per prism, their corners computed in one call
    for a in actors:
        box = a.box
        if a.kind == "pedestrian":
            boxes += [[*box[:3], 0.35, 0.45], [*box[:3], 0.24, 0.24]]
            parts += [(0.0, a.height - 0.28, a.color, "pedestrian"), (a.height - 0.28, a.height, (210, 170, 140),
                                                                      "pedestrian")]
        elif a.behaviour == "prop":
            boxes.append(box)
            parts.append((0.0, a.height, a.color, "static"))
        else:
            kind = "vehicle" if a.kind == "vehicle" else "static"
            back = 0.1 * a.length * heading_vector(box[2])
            boxes += [box, [box[0] - back[0], box[1] - back[1], box[2], 0.55 * a.length, 0.9 * a.width]]
            glass = tuple(int(0.5 * c + 40) for c in a.color)
            parts += [(0.25, 0.55 * a.height + 0.2, a.color, kind), (0.55 * a.height + 0.2, a.height, glass, kind)]
    for light in (light for light in world.ground.lights if near(light.position)):
        boxes += [[*light.position, 0.0, POLE_SIZE, POLE_SIZE], [*light.position, light.facing, 0.35, 0.45]]
        parts += [(0.0, 4.2, POLE, "pole"), (3.4, 4.6, (30, 30, 30), "pole")]
        state = world.town.junctions[light.junction].light_state(light.road, world.time)
        centre = light.position + 0.18 * heading_vector(light.facing)
        seen = _off_axis_deg(light.facing, ego - light.position) <= VISOR_DEG
        for k, name in enumerate(("red", "yellow", "green")):
            lit = seen and state == name
            panels.append(Panel(_disc(centre, light.facing, 4.35 - 0.4 * k, 0.14), LAMP[name] if lit else LAMP_OFF,
                                emissive=lit))
    for sign in (sign for sign in world.ground.signs if near(sign.position)):
        boxes.append([*sign.position, 0.0, POLE_SIZE, POLE_SIZE])
        parts.append((0.0, 2.2, POLE, "pole"))
        front = 0.05 * heading_vector(sign.facing)
        face = STOP_RED if _off_axis_deg(sign.facing, ego - sign.position) < 90 else SIGN_BACK
        panels.append(Panel(_disc(sign.position + front, sign.facing, 2.35, 0.38, n=8), face))
    if boxes:
        corners = box_corners(np.array(boxes, dtype=float))
        prisms = [Prism(c, z0, z1, color, kind) for c, (z0, z1, color, kind) in zip(corners, parts)]
    return prisms, panels


def _off_axis_deg(facing: float, towards: np.ndarray) -> float:
    """Degrees (0-180) between yaw `facing` and the plan direction `towards` (2,)."""
    return abs(math.degrees(wrap_angle(math.atan2(towards[1], towards[0]) - facing)))


def _disc(centre: np.ndarray, facing: float, z: float, radius: float, n: int = 10) -> np.ndarray:
    """A vertical n-gon facing `facing` (yaw), centred at (centre, z)."""
    side = np.array([-math.sin(facing), math.cos(facing)])
    t = np.linspace(0, 2 * math.pi, n, endpoint=False) + math.pi / n
    xy = centre[None] + side[None] * (radius * np.cos(t))[:, None]
    return np.column_stack([xy, z + radius * np.sin(t)])
