"""The ego's sensors and the step's privileged truth.

Sensors: three cameras (left, front, right), the LiDAR, GNSS, IMU and speedometer with
noise, the target point (the next route node at least 7.5 m away, ego frame) and the route
command. Truth: every actor's box, class and velocity in the ego frame, light states, the
junction flag, and the 20x20x7 object-map target in the model's layout (`m2da.objects.encode`);
the future-waypoint label comes from the drive's poses (`future_waypoints`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from m2da import objects
from m2da.config import ObjectMapConfig
from m2da.geometry import to_frame, wrap_angle

from .camera import CAMERAS, Renderer
from .lidar import Lidar, LidarSpec
from .route import COMMANDS
from .scene import bodies
from .town import advance_along
from .weather import look
from .world import World

LIDAR = LidarSpec()
TARGET_MIN_DISTANCE = 7.5  # m: route nodes nearer than this are passed over, as CARLA's route planner does
OBJECT_MAP = ObjectMapConfig()


@dataclass
class SensorFrame:
    """stamp: integer ns of simulation time; images: name -> HxWx3 uint8 RGB; lidar (N, 4)
    float32 ego frame; gnss (x, y) m and compass (rad), noisy; imu: accel (m/s^2) and yaw
    rate (rad/s); speed m/s (noisy); target_point (2,) m ego frame; command: a COMMANDS name."""

    stamp: int
    images: dict[str, np.ndarray]
    lidar: np.ndarray
    gnss: tuple[float, float]
    compass: float
    imu: tuple[float, float]
    speed: float
    target_point: np.ndarray
    command: str
    pose: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))


class Sensors:
    """read() -> SensorFrame of the world's current step. cameras/lidar False skips them."""

    def __init__(self, world: World, cameras: bool = True, lidar: bool = True, lidar_spec: LidarSpec = LIDAR):
        self.world = world
        self.renderer = Renderer(world.ground) if cameras else None
        self.lidar = Lidar(lidar_spec) if lidar else None
        self.look = look(world.cfg.weather, world.cfg.daylight)
        self.rng = np.random.default_rng(world.cfg.seed + 7919)
        self.index: int | None = None

    def progress(self) -> int:
        """Index of the route point the ego has reached: the nearest of all at the first
        read, then searched in a window ahead of the last one."""
        pts, ego = self.world.route.points, self.world.ego.position
        if self.index is None:
            self.index = int(np.argmin(np.linalg.norm(pts - ego, axis=1)))
        self.index = advance_along(pts, self.index, ego)
        return self.index

    def read(self) -> SensorFrame:
        w = self.world
        ego = (w.ego.x, w.ego.y, w.ego.yaw)
        prisms, panels = bodies(w)
        images = {}
        if self.renderer is not None:
            for spec in CAMERAS:
                images[spec.name] = self.renderer.render(spec, ego, prisms, panels, self.look, self.rng)
        points = np.zeros((0, 4), np.float32)
        if self.lidar is not None:
            points = self.lidar.scan(ego, prisms, self.look.lidar_noise, self.look.lidar_dropout, self.rng)
        i = self.progress()
        route = w.route
        ahead = route.nodes[route.nodes > i]
        far = ahead[np.linalg.norm(route.points[ahead] - w.ego.position, axis=1) > TARGET_MIN_DISTANCE]
        target_idx = int(far[0]) if len(far) else len(route.points) - 1
        target = w.to_ego(route.points[target_idx])[0]
        gnss = (w.ego.x + self.rng.normal(0, 0.3), w.ego.y + self.rng.normal(0, 0.3))
        return SensorFrame(stamp=int(round(w.time * 1e9)), images=images, lidar=points, gnss=gnss,
                           compass=w.ego.yaw + self.rng.normal(0, 0.01),
                           imu=(w.ego.accel + self.rng.normal(0, 0.05), w.ego.yaw_rate + self.rng.normal(0, 0.005)),
                           speed=max(w.ego.speed + self.rng.normal(0, 0.05), 0.0), target_point=target,
                           command=COMMANDS[int(route.commands[min(i + 5, len(route.points) - 1)])], pose=ego)


def truth(world: World, cfg: ObjectMapConfig = OBJECT_MAP) -> dict:
    """Privileged labels of the current step, ego frame: boxes (N, 5), kinds, velocity (N, 2),
    ids; light states by (junction, road); junction flag; object-map target (G, G, 7)."""
    boxes, kinds, vel, ids = world.actor_arrays()
    rel = world.to_ego(boxes[:, :2]) if len(boxes) else np.zeros((0, 2))
    yaw = wrap_angle(boxes[:, 2] - world.ego.yaw) if len(boxes) else np.zeros(0)
    c, s = math.cos(world.ego.yaw), math.sin(world.ego.yaw)
    vel_ego = np.column_stack([c * vel[:, 0] + s * vel[:, 1], -s * vel[:, 0] + c * vel[:, 1]]) if len(vel) \
        else np.zeros((0, 2))
    ego_boxes = np.column_stack([rel, yaw, boxes[:, 3:5]]) if len(boxes) else np.zeros((0, 5))
    moving = np.array([k != "static" for k in kinds], dtype=bool)
    speeds = np.hypot(vel[:, 0], vel[:, 1]) if len(vel) else np.zeros(0)
    agents = np.column_stack([ego_boxes[:, :2], ego_boxes[:, 2], ego_boxes[:, 3], ego_boxes[:, 4], speeds])
    return {"boxes": ego_boxes, "kinds": kinds, "velocity": vel_ego, "ids": ids, "lights": light_states(world),
            "junction": world.town.in_junction(world.ego.position) is not None,
            "object_map": objects.encode(agents[moving], cfg)}


def light_states(world: World) -> dict[tuple[int, int], str]:
    """(junction id, road id) -> 'red' | 'yellow' | 'green' of every light now."""
    return {(j.id, r): j.light_state(r, world.time) for j in world.town.junctions if j.control == "lights"
            for r in j.roads}


def future_waypoints(poses: np.ndarray, index: int, count: int = 10, every: int = 10) -> np.ndarray:
    """The ego's next `count` positions, `every` steps apart (0.5 s at 20 Hz), in the ego frame
    of step `index`: the waypoint label of that step. poses (T, 3) world (x, y, yaw) of a
    drive; past its end the last pose repeats (the vehicle stood still)."""
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 3 or not 0 <= index < len(poses):
        raise ValueError(f"poses of shape {poses.shape}, index {index}: expected (T, 3) and 0 <= index < T")
    picks = np.minimum(index + every * np.arange(1, count + 1), len(poses) - 1)
    return to_frame(poses[picks, :2], *poses[index])
