"""Control from a plan: pure pursuit steering, PID speed, and the paper's safety heuristic (numpy only).

Steering aims at the point `aim_distance` m along the plan (further at speed, `aim_time`),
and turns the wheels by pure pursuit: onto the circle through that point, for the car's
`wheelbase` and `max_steer_angle` (`pure_pursuit`). InterFuser's turn PID (`steering`
'pid', the paper's controller) on the angle to the point turned the car about half as
much: fed the expert's own path, it left the route by up to 1.3 m in junctions against
0.6 m (`smoke`), and with the learnt plan it ran wide of a left turn on `smoke_1` and
stood off the road (`make demo`, 89e68105).

With `aim_span` above 1 the wheels follow the median of the circles through the plan's points
from the look-ahead to `aim_span` times it. A plan's near points can point the wrong way: on
`long10` route 0, in a left turn of 12 m radius, the shipped `lite` put its first two waypoints
0.6-1.2 m right at 2.5-3.7 m ahead while the rest turned left; aimed at the point 4 m along,
the car steered right (up to -0.73), stopped turning and left the route. The median over 4-8 m
kept it at +0.1 to +0.3, and on the 440 s of that drive before the turn it steered as the one
point did (correlation 0.96, 95% of the steps within 0.1). It is not the default (1): in closed
loop with `aim_span` 2, `make demo` scored DS 71.7 against 75.0 (`smoke_0` 68 m outside its
lanes against 50, a nudge straight into a left turn), and `long10` route 0 stood for good at its
first light (DS 3.0 against 79.3; the red light output there was 0.89 at green, 0.33-0.40 at
red), a drive that parted from the other at its first stop; neither reached the turn above.

InterFuser and TransFuser aim at the mean of the first two waypoints, 1-3 m ahead at our
speeds. The first waypoint of a
learnt plan carries most of its lateral error (on `long10` route 4 the shipped `lite` put it
0.2-0.4 m left at 1.4 m ahead while the rest of its plan went straight), and at that range a
few tenths of a metre are 10-15 degrees of steering: with that aim the car left its lane on
4 of 5 `long10` cuts, and on none with a 4 m aim (`docs/eval/history.md`, "`long10`").

A red light or stop sign stops the car past where the heads first said so, at `stop_decel`
(2 m/s^2), instead of braking at once as InterFuser does: the target speed is at most
sqrt(2 stop_decel d) with d the distance still to go, and 0 once the car has stood (its
plan may stop it sooner, at the line). d starts at `stop_distance` (8 m), or, for a stop
within `creep_window` s (10) of standing for one and if less, at (v + `stop_margin`)^2 /
(2 stop_decel) for the speed v the car had then: the heads learnt the expert's stop, which
begins where that much is left to 1 m before the line; a red light firing within
`commit_after` m (1) of moving off from a stand for one stands it again at once
(`Controller._after_stand`), and one within `commit_after` m of a stop for one that ended
before the car stood goes on from what that stop had left, if less, but no shorter than a
stop at stop_decel (`Controller._stop_ramp`). With `creep_plan` m set (0, the default: off),
a creep's stand goes on once its plan has reached that far for 2 s
(`Controller._creep_goes`). A car that had stood at a red light
4-6 m back crept on as the output fell, and at the next firing, at 0.7-3 m/s, a fixed 6 m
took it over the line (three lights on `long10` route 0, bf16). With the shorter distance
for every stop (session 12) the car stood 7.7-7.8 m back on its first approach, where the
red light output read 0.33-0.47 through green and red alike, above its 0.30 threshold: on a
run of `long10` route 1 it stood there for over two minutes. Both outputs are held
(`Held`): one counts from its first step at its threshold until it has been below it for
`signal_hold` s (2); once on, the red light's counts while it stays at `signal_release` (3/4)
of its threshold: standing 4.7 m back at a red light (`long10` route 1, light 2558) the output
of `4b9f73c2` read 0.16-0.26 under its 0.30, and each end of the stop and fresh firing let the
car creep 0.5 m more, until it stood past the line where the light left the band and it drove
on at red. Half the threshold was too little for the next weights: standing 2.7 m back at
`smoke_0`'s light, `4c2ae314` read 0.35-0.38 at red and 0.21 at green, over half its 0.35, and
the car stood through two green phases.
A stop sign, once seen and confirmed (its output has read `stop_sign_confirm`; a glimpse
under that which falls away for `stop_sign_glimpse` s stops nothing), stops the car whatever
its output does next, and a stand with more than `stop_sign_slack` m of its stop still to go
does not count (`Controller._short_of_sign`). Near the line the sign
or light leaves the signal band's view, and the outputs dropped there for a frame or two:
each drop ended the stop and the next firing began a fresh `stop_distance`, so the car ran
stop signs and a red light (`make demo`, `smoke_0`, 89e68105). Our heads learnt the
expert's "stopping for it now", which begins 8.6 m before the line at 4 m/s. A full brake
there (8 m/s^2 here) stood the car outside the stop zone a stop sign must be stopped in (the
last 6 m before the line), and so did a ramp down at 2 m/s^2 from the speed it found: at
the learnt plan's 2.5-3 m/s it stood 9 m before the line (`smoke_0`), where a light also
looks as it never does in the expert's data.

Safety (InterFuser's, used by M2DA): with t = safety_dt, find the largest next speed v1
such that some v2 keeps

    (v0 + v1) t <= 2 s1,   (v0 + v1) t + (v1 + v2) t <= 2 s2,
    |v1 - v0| / t <= a_max,   |v2 - v1| / t <= a_max,   0 <= v1, v2 <= v_max,

where s1 and s2 are the free distances along the planned path before the ego box would
touch a tracked agent's box (now or predicted at t, resp. up to 2t) or a static obstacle.
It is a linear program in (v1, v2) and `safe_speed` solves it in closed form. From a stand
(below `brake_speed`: the measured speed of a standing car reads up to 0.14 m/s) the car
moves off only once s1 is at least `start_gap` (1 m): standing at the edge of a
static obstacle's gap, where the free distance flips between 0 and a sweep step or two as
LiDAR cells come and go, the program allowed a first step now and then among full brakes,
and each one-step throttle pulse (about 0.15 m/s) restarted the scorer's 180 s of standing
before a route is declared blocked (`long10` route 3 stood 465 s before it was; route 7 never
was, session 18).

Static obstacles are the LiDAR's occupied cells (`preprocess.bev_obstacles`: at least
`lidar_obstacle_points` points above the ground in a BEV cell). The tracks alone come
from the object map, and where it detects nothing (the shipped `lite`'s) the car drove
into pedestrians, cars and props (`make demo`, `smoke_1`, 89e68105). Their free distance
counts from `static_gap` m before them, so that a car stopped behind one has room to steer
around it: a car that has stood blocked by static obstacles for `nudge_after` s drives
straight on, shifted sideways past them (`Nudge`). With the LiDAR brake alone, a car that had drifted to the
kerb stood behind a parked car for good (`make demo`, `smoke_0`).

What stands beside the body, from its centre to its front and within `side_band` m of its
sides, limits the steer toward it, so that the turning car's inner side keeps `side_margin` m
from it; the LiDAR does not see there, so the points it saw are remembered
(`side_memory`). The sweep follows the plan, and pure pursuit cuts inside it: on `long10`
route 3 (session 27) the car turned into the corner of a car standing askew beside it.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .config import ControllerConfig
from .geometry import boxes_overlap, point_box_gap, wrap_angle
from .side_memory import SideMemory, steer_limits
from .tracking import Tracks

STANDING = 0.1  # m/s: below this the car stands (as the stop sign rule of the leaderboard counts it)


class Held:
    """step(p, stamp) -> True from a step with p >= `threshold` until `hold` s (stamps in ns)
    after the last step with p >= `release` (at most `threshold`) while on: a crossing that a
    frame or two below it does not end, nor an output that sags without falling.

    drop (0: off): a fall to below `drop` times the highest p since it last fired also counts
    as below, and it fires again only over that level, until p has been under `release` for
    `hold` s (the car has left that light behind). A single frame under it used to do: standing
    3.8 m before a light at green on `long10` route 6 (session 19), the output read 0.26 for
    a frame and then 0.43, which fired again with the highest reading gone, and the car stood
    through the green phase. Standing at a line, the red light output read 0.97
    at red and 0.38-0.40 at green (`long10` route 1), over its 0.35 threshold: the level of the
    output there says where the car stands as much as what the light shows, its fall says the
    light changed. The red light's drop was 0.6 until the car stood for lights where the
    expert's stop from its speed ends (`Controller._stop_ramp`), 2.7-3.7 m before the line:
    there `b03898fc` read 0.94-0.99 at red and 0.57-0.69 at green, a stop at 0.69 lasted
    until the patience ran out 7 s into the green (`make demo`'s `smoke_0`), and one that
    0.57 ended fired again at 0.63-0.69, so the car stood through the green (`long10` route 3,
    session 47). At 0.75 no stand at red or yellow in 12 recorded drives (70 stands, sessions
    44-46) read under it for longer than 0.8 s. `relax(drop)` uses another drop until p has
    been under `release`."""

    def __init__(self, hold: float, threshold: float, release: float | None = None, drop: float = 0.0):
        self.hold, self.threshold, self.drop, self.base_drop = hold, threshold, drop, drop
        self.release = threshold if release is None else release
        self.last_on: int | None = None
        self.peak = 0.0  # the highest p since it last fired, until p has been under release for hold s
        self.below_since: int | None = None  # stamp from which p has been under release

    def relax(self, drop: float) -> None:
        self.drop = drop

    def on(self, stamp: int) -> bool:
        return self.last_on is not None and (stamp - self.last_on) * 1e-9 <= self.hold

    def step(self, p: float, stamp: int) -> bool:
        if p >= self.release:
            self.below_since = None
        elif self.below_since is None:
            self.below_since = stamp
        if self.below_since is not None and (stamp - self.below_since) * 1e-9 >= self.hold:
            self.peak, self.drop = 0.0, self.base_drop
        level = self.drop * self.peak
        if p >= max(self.threshold, level) or (p >= max(self.release, level) and self.on(stamp)):
            self.last_on = stamp
            self.peak = max(self.peak, p)
        return self.on(stamp)


class PID:
    """u = kp e + ki mean(window of e) + kd (e - previous e)."""

    def __init__(self, kp: float, ki: float, kd: float, window: int):
        self.kp, self.ki, self.kd = kp, ki, kd
        self.errors: deque[float] = deque(maxlen=window)

    def reset(self) -> None:
        self.errors.clear()

    def step(self, error: float) -> float:
        self.errors.append(error)
        integral = float(np.mean(self.errors))
        derivative = self.errors[-1] - self.errors[-2] if len(self.errors) > 1 else 0.0
        return self.kp * error + self.ki * integral + self.kd * derivative


def safe_speed(v0: float, s1: float, s2: float, cfg: ControllerConfig) -> float | None:
    """The exact optimum v1 of the safety program, or None when no (v1, v2) satisfies it.

    Eliminating v2 leaves v1 <= (2 s2/t - v0) / 2 and v1 <= (2 s2/t - v0 + a t) / 3;
    the other bounds act on v1 directly.
    """
    t, a = cfg.safety_dt, cfg.max_accel
    upper = min(cfg.max_speed, v0 + a * t, 2 * s1 / t - v0, (2 * s2 / t - v0) / 2, (2 * s2 / t - v0 + a * t) / 3)
    lower = max(0.0, v0 - a * t)
    return upper if upper >= lower else None


def pure_pursuit(aim: np.ndarray, wheelbase: float, max_steer: float) -> float:
    """Steer in [-1, 1] (max_steer rad of wheel at 1) that drives the car, wheelbase m,
    along the circle from its pose through `aim` (2,) m in the ego frame; for several aim
    points (K, 2), along the median of their circles' curvatures."""
    aim = np.asarray(aim, dtype=float).reshape(-1, 2)
    curvature = float(np.median(2 * aim[:, 1] / np.maximum((aim ** 2).sum(axis=1), 1e-6)))  # 2 sin(alpha) / d
    return float(np.clip(math.atan(wheelbase * curvature) / max_steer, -1.0, 1.0))


def path_samples(waypoints: np.ndarray, step: float, distance: float) -> np.ndarray:
    """Poses (S, 4) [x, y, heading, arc length] every `step` m along origin -> waypoints,
    continued straight past the last waypoint up to `distance` m in all."""
    points = np.vstack([[0.0, 0.0], np.asarray(waypoints, dtype=float).reshape(-1, 2)])
    seg = np.diff(points, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    keep = seg_len > 1e-3
    seg, seg_len = seg[keep], seg_len[keep]
    if len(seg) == 0:
        seg, seg_len = np.array([[1.0, 0.0]]), np.array([1.0])
        points = np.zeros((1, 2))
    else:
        points = np.vstack([[0.0, 0.0], np.cumsum(seg, axis=0)])
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    s = np.arange(0.0, distance + 1e-9, step)
    idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    along = (s - cum[idx])[:, None]
    xy = points[idx] + along * np.stack([np.cos(heading[idx]), np.sin(heading[idx])], 1)
    return np.column_stack([xy, heading[idx], s])


def free_distance(samples: np.ndarray, obstacles: np.ndarray, ego_size: tuple[float, float]) -> float:
    """Arc length (m) the ego box can sweep along `samples` (from `path_samples`) before it
    touches any of `obstacles` (N, 5): the last free sample's, 0 if it touches at once."""
    if len(obstacles) == 0:
        return float(samples[-1, 3])
    ego = np.column_stack([samples[:, :3], np.full(len(samples), ego_size[0]), np.full(len(samples), ego_size[1])])
    return _free_until(samples, boxes_overlap(ego, obstacles).any(1))


def free_distance_points(samples: np.ndarray, points: np.ndarray, ego_size: tuple[float, float]) -> float:
    """`free_distance` for obstacle points (N, 2), such as the LiDAR's occupied cells."""
    reach = math.hypot(*ego_size) / 2
    low, high = samples[:, :2].min(0) - reach, samples[:, :2].max(0) + reach
    points = points[np.all((points >= low) & (points <= high), axis=1)]  # thousands, most far from the path
    if len(points) == 0:
        return float(samples[-1, 3])
    ego = np.column_stack([samples[:, :3], np.full(len(samples), ego_size[0]), np.full(len(samples), ego_size[1])])
    return _free_until(samples, (point_box_gap(points, ego) <= 0).any(1))


def _free_until(samples: np.ndarray, hit: np.ndarray) -> float:
    """The arc length of the last sample before the first that hits (S,) bool."""
    if not hit.any():
        return float(samples[-1, 3])
    first = int(np.argmax(hit))
    return float(samples[first - 1, 3]) if first > 0 else 0.0


def meets_standing(predicted: np.ndarray, cfg: ControllerConfig) -> np.ndarray:
    """(N,) bool: the tracks whose predicted boxes (H, N, 5), at any horizon, overlap the car's
    `collision_buffer` box where it stands now. Braking for where such a mover goes stops the
    car in its way: on `long10` route 4 (repetition 3, `b03898fc`), mid-turn at 539.75 s, an
    emergency stop for a crossing car's prediction, and the car ran into it at 541.2 s, where
    the drive without tracks had passed 0.65 m ahead of it. For them only where they are
    counts, as before the LiDAR tracks."""
    here = np.array([[0.0, 0.0, 0.0, *cfg.collision_buffer]])
    return np.any([boxes_overlap(here, boxes)[0] for boxes in predicted], axis=0)


def static_free(samples: np.ndarray, static: np.ndarray, cfg: ControllerConfig) -> float:
    """How far (m) the path `samples` is free of static obstacle points (N, 2), counted
    `static_gap` m before them. Points already inside the `collision_buffer` box where the car
    stands are swept with its body alone (`ego_size`): on `long10` route 6 (sessions 23 and 26)
    the car stood with a light pole 0.17 m off its right side, inside the box's 0.2 m margin,
    where no path was free, not even straight on past it. Tried in session 24, when the red
    light output then held route 6's car inside the junction for 44 s, after which it nudged 60
    degrees left into the opposite lanes, and taken back; in session 26 no firing held it there,
    it drove on past the pole (DS 99.6), and the replays of routes 1, 2, 5, 7, 8 and 9 change
    nowhere before main's own first change."""
    here = np.array([[0.0, 0.0, 0.0, *cfg.collision_buffer]])
    inside = point_box_gap(static, here)[0] <= 0
    free = min(free_distance_points(samples, static[~inside], cfg.collision_buffer),
               free_distance_points(samples, static[inside], cfg.ego_size))
    return free if free >= samples[-1, 3] else max(0.0, free - cfg.static_gap)


def driven(waypoints: np.ndarray, speed: float, cfg: ControllerConfig, distance: float | None = None) -> np.ndarray:
    """Poses (S, 4) like `path_samples`' (every `sweep_step` m up to `distance`, by default
    `sweep_distance`) of the car following the plan (W, 2), continued straight past its end,
    as the controller steers it at `speed` m/s: pure pursuit toward the point
    `max(aim_distance, aim_time * speed)` m on along the plan from the nearest, through a
    kinematic bicycle (`wheelbase`, `max_steer_angle`). The plan is sampled to `sweep_distance`
    whatever `distance` is, so that a shorter path is the start of the longer one. The car lags
    a plan that turns harder than it can: on `long10` route 3 (repetition 3, session 35) a
    nudge's plan went 3.5 m left within 4 m, its sweep was free, and the car, at full lock for
    1 m and less after it, met the corner of the box it was steering round."""
    step = cfg.sweep_step
    look = max(cfg.aim_distance, cfg.aim_time * speed)
    path = path_samples(waypoints, step, cfg.sweep_distance + look)[:, :2].tolist()  # floats: ~100 small steps
    lead = int(round(look / step))
    max_steer = math.radians(cfg.max_steer_angle)
    poses = []
    x = y = heading = 0.0
    nearest = 0
    for i in range(int(round((cfg.sweep_distance if distance is None else distance) / step)) + 1):
        poses.append((x, y, heading, i * step))
        while nearest + 1 < len(path) and (math.dist(path[nearest + 1], (x, y)) <= math.dist(path[nearest], (x, y))):
            nearest += 1
        ax, ay = path[min(nearest + lead, len(path) - 1)]
        c, s = math.cos(heading), math.sin(heading)
        ax, ay = (ax - x) * c + (ay - y) * s, (ay - y) * c - (ax - x) * s  # in the car's frame at this pose
        wheel = min(max(math.atan(cfg.wheelbase * 2 * ay / max(ax * ax + ay * ay, 1e-6)), -max_steer), max_steer)
        turn = step * math.tan(wheel) / cfg.wheelbase  # pure pursuit's circle through the aim, at most full lock
        mid = heading + turn / 2
        x, y, heading = x + step * math.cos(mid), y + step * math.sin(mid), heading + turn
    return np.array(poses)


def shifted(waypoints: np.ndarray, offset: float, ramp: float) -> np.ndarray:
    """The plan (W, 2) moved `offset` m to its left (negative: right), square to its own
    direction, by an amount that grows from 0 at the car to all of it at `ramp` m along."""
    points = np.vstack([[0.0, 0.0], waypoints])
    direction = np.gradient(points, axis=0)[1:]
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-9)
    along = np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))
    normal = np.column_stack([-direction[:, 1], direction[:, 0]])
    return waypoints + normal * (offset * np.minimum(1.0, along / ramp))[:, None]


class Nudge:
    """step(waypoints, speed, static, dt, yaw, held) -> the plan (W, 2) to drive, shifted around static obstacles.

    Once the car has stood (below `brake_speed`) for `nudge_after` s with static obstacles
    less than `nudge_clear` m along its plan, and its plan goes on (its end at least
    `aim_distance` m ahead), it nudges for the next `nudge_clear` m plus a car length, or
    until the learnt plan is free for `nudge_clear` m again. With a plan that goes on
    straight (its end within `nudge_heading` degrees of the car's heading), on each step it
    drives straight on along the heading it had when the nudge began (by the compass; without
    one, where it points now), shifted sideways to the overtaking side `pass_side` (and
    only for a pass, below, to the other side where that one stays shut) by the least offset in 0.25 m steps (at most
    `nudge_max`) that frees the next `nudge_clear` m, and two steps more (with one, the
    turning car's side clipped the parked car, `smoke_0`). As the car moves out, the obstacle
    moves toward its side and the offset shrinks. The learnt plan turned back to the kerb it
    had drifted to and into the parked car, shifted or not (`make demo`, `smoke_0`); so did a
    path fixed in the world, with the pose's 0.5 m of noise (the compass's is 0.01 rad). A
    pedestrian crossing moves out of the way within `nudge_after`; a parked car does not; nor
    does a car queued at a red light until it turns green, up to 18 s after it turned yellow.
    Until session 20 a straight nudge took the least offset on either side (first the side the
    plan's end lay on): behind `long10` route 3's broken-down car in the right lane at a
    light's line the plan's end lay 0.0 m right, the kerb's side freed the way by less (the
    LiDAR sees no kerb), and the car went over the pavement into the junction's corner and
    stood for good before its light pole.
    With `nudge_after` 3 s the car nudged round one that stood 0.8 m left of its lane's centre,
    went on off the road once it had left at green, and entered the junction at red (`long10`
    route 1, light 4037, session 16); at 22 s a parked car costs 19 s more.

    A nudge in a turn drove straight on off the road: on `long10` routes 0 and 1 (bf16,
    `f8835ca`) the nudges that left the route began with the plan's end 16-63 degrees off the
    heading, those that got past a parked car within 6. After `pass_after` s blocked (longer
    than a red phase, so that a queue at a light is waited for) the offset may reach
    `pass_max`, a lane: a car broken down in its lane, which the expert passes by a lane
    change, needs about 2 m (`long10` route 2 stood behind one for good). Straight on from
    where the car pointed, that pass turned it 34 degrees out and took it 6.9 m across.

    While a red light holds the car (`Controller._red_light`) the count of standing blocked
    stops, and it goes on at green: a queued car goes within seconds of green, a broken-down
    one does not. `long10` route 3's `obstacle` scenario is a broken-down car at a light's
    line; a count that restarted at each red (session 19, first try) stood the car behind it
    through every green phase, as the red phases gave it 11-13 s of green each.

    In a turn (with `nudge_turns`) it drives the learnt plan of each step instead, shifted in
    the same way, by at most `nudge_max`, or `pass_max` after `pass_after`: the plan has the
    turn that straight on lacks. At 1.5 m the car stood for good behind `long10` route 7's
    broken-down car in the exit of a left turn (session 18), which the expert passes by a lane
    change. On
    `long10` routes 0 and 1 (session 13) the car had cut a junction turn and stood for good
    before a pole 5 m ahead, its plan turning 16-37 degrees past it. A nudge that stands with
    no offset on its side freeing the way ends, and the next tries both sides: on route 0 one
    began to the left, moved 0.6 m, and stood there for good with the right side free. Its
    stand's count goes on unless the car moved on the nudge: on `long10` route 1 (repetition
    1, session 49) the car stood on the grass 0.5 m behind a box after running wide in a left
    turn, a 1.5 m shift was free for a frame every 22 s and shut the next, and as each such
    nudge began the count afresh the pass came 190 s after the stand began, not 30 s.

    Before any of that, after `late_turn_after` s stood blocked, a turn is put off: if going
    straight on first (along the heading it had then, at most `late_turn_max` m) frees the
    learnt plan, moved on by that distance, for `nudge_clear` m, the car goes straight on at
    least that far and then until the learnt plan from where it is is free, at most
    `late_turn_max` m, and turns from there. In right turns at lights on `long10` routes 6
    and 8 (session 22) the car came to stand 1.0-1.1 m inside the route, heading 15 degrees
    right of it, with the light's pole 0.6 m (route 8) or 2.6 m (route 6) ahead of its front
    and 0.5-0.75 m right of its side. The learnt plan's turn swept the pole; going straight on
    0.5-2.5 m first would have freed it. Route 8 stood 22 s, nudged at red and ran the light;
    route 6 stood there for good. The plan learnt further on is not the one moved on: on
    route 6 (session 23) a car that went only as far as freed the moved plan found the new
    plan blocked again, three times, and came to stand with the pole 0.2 m off its side,
    inside the swept box's margin, where nothing is free. Nor is a plan free for a frame free
    for the next: at route 8's second right turn a car that turned as soon as it was, 0.4 m
    on, had its free distance fall from 25 m to 0.5 within 0.15 s, and again at 186 s.

    A shift frees the way only if the path the car drives on it (`driven`, at `nudge_speed`)
    is free too, and while the car nudges the safety program sweeps that path as well as the
    plan. A shift is tried over `aim_distance` m first, then over a half and a quarter of it,
    which the car drives at full lock for longer. On `long10` route 3 (repetition 3, session
    35) the car stood 3.3 m behind the `obstacle` scenario's broken-down car, askew in its
    lane; the pass's plan went 3.5 m left within 4 m, its sweep was free, and the car, at full
    lock for 1 m and less after it, met the broken-down car's corner at 95 s with its own.
    """

    STEP = 0.25  # m between the offsets tried
    LATE_STEP = 1.0  # m between the distances a turn may be put off by
    MARGIN = 2  # steps added to the least freeing offset: the car lags its path as it turns out
    RAMPS = np.array([1.0, 0.5, 0.25])  # times aim_distance: the lengths over which a shift is tried, gentlest first

    def __init__(self, cfg: ControllerConfig):
        self.cfg = cfg
        self.left: float | None = None  # metres still to nudge for, while nudging
        self.late: float | None = None  # metres driven straight on, while putting a turn off
        self.late_least = 0.0  # m: the least it goes straight on, the distance that freed the plan moved on
        self.side = 1.0
        self.offset = 0.0
        self.blocked_for = 0.0  # s stood blocked, nudging or not
        self.reach = cfg.nudge_max  # m: the most offset of this nudge
        self.start_yaw: float | None = None  # rad: the compass when it began
        self.turning = False  # whether this nudge shifts the learnt plan (in a turn) or drives straight on
        to_next_sample = math.ceil((cfg.nudge_clear + cfg.static_gap) / cfg.sweep_step - 1e-9) * cfg.sweep_step
        self.clear_distance = min(to_next_sample, cfg.sweep_distance)  # m swept to tell whether a plan is clear
        x = np.arange(1.0, cfg.nudge_clear + cfg.aim_distance + 1.0)
        self.ahead = np.column_stack([x, np.zeros_like(x)])  # straight on, 1 m apart

    def clear(self, waypoints: np.ndarray, static: np.ndarray) -> bool:
        """Whether the plan (W, 2) is free (`static_free`) for `nudge_clear` m. It is swept only
        as far as that takes (`nudge_clear` + `static_gap`, to the next sample), which decides
        it as the whole `sweep_distance` would, with half the samples."""
        return self._clear_along(path_samples(waypoints, self.cfg.sweep_step, self.clear_distance), static)

    def driven_clear(self, waypoints: np.ndarray, static: np.ndarray) -> bool:
        """Whether the plan (W, 2) and the path the car drives on it at `nudge_speed`
        (`driven`) are both `clear`."""
        cfg = self.cfg
        return self.clear(waypoints, static) and self._clear_along(
            driven(waypoints, cfg.nudge_speed, cfg, self.clear_distance), static)

    def _clear_along(self, samples: np.ndarray, static: np.ndarray) -> bool:
        """Whether poses (S, 4) up to `clear_distance` are free of `static` for `nudge_clear` m."""
        return static_free(samples, static, self.cfg) >= self.cfg.nudge_clear

    @property
    def active(self) -> bool:
        """Whether it drives a plan of its own (a nudge, or a turn put off) this step."""
        return self.left is not None or self.late is not None

    def late_turn(self, waypoints: np.ndarray, static: np.ndarray) -> float | None:
        """The least distance (m, in 1 m steps up to `late_turn_max`) that the car may go
        straight on first to free the learnt plan (W, 2) moved on by it for `nudge_clear` m
        (the straight metres swept too), or None."""
        for d in np.arange(self.LATE_STEP, self.cfg.late_turn_max + 1e-9, self.LATE_STEP):
            later = np.vstack([[d, 0.0], waypoints + [d, 0.0]])
            if self.clear(later, static):
                return float(d)
        return None

    def straight(self, waypoints: np.ndarray) -> bool:
        """Whether the plan (W, 2) goes on straight: its end at least `aim_distance` m ahead,
        within `nudge_heading` degrees of the car's heading."""
        x, y = waypoints[-1]
        angle = abs(math.degrees(math.atan2(y, x)))
        return math.hypot(x, y) >= self.cfg.aim_distance and angle <= self.cfg.nudge_heading

    def step(self, waypoints: np.ndarray, speed: float, static: np.ndarray, dt: float,
             yaw: float | None = None, held: bool = False) -> np.ndarray:
        """dt: s since the last step; yaw: the compass (rad, world), to keep to the heading
        the nudge began with (None: straight on from where the car points now); held: a red
        light holds the car, which stops the count of standing blocked (it goes on at green)."""
        cfg = self.cfg
        self.offset = 0.0
        if cfg.nudge_max <= 0:
            return waypoints
        x, y = waypoints[-1]
        goes_on = math.hypot(x, y) >= cfg.aim_distance
        learnt_clear = functools.cache(lambda: self.clear(waypoints, static))  # swept once a step, if at all
        if self.late is not None:
            self.late += speed * dt
            if self.late < cfg.late_turn_max and (self.late < self.late_least or not learnt_clear()):
                return self._straight_on(yaw)
            self.late = None  # the learnt plan is free from here, or it has gone late_turn_max: it turns
        if self.left is not None:
            self.left -= speed * dt
            self._count_stand(speed < cfg.brake_speed, dt, held)  # on while it stands nudging, afresh once it moves
            if self.left <= 0 or (goes_on and learnt_clear()):
                self.left = None  # driven its length, or the learnt plan is free again
        if self.left is None:
            blocked = (speed < cfg.brake_speed and goes_on
                       and (cfg.nudge_turns or self.straight(waypoints))
                       and not learnt_clear())  # noisy at a stand
            self._count_stand(blocked, dt, held)
            least = self.late_turn(waypoints, static) if blocked and self.blocked_for >= cfg.late_turn_after else None
            if least is not None:
                self.late, self.late_least, self.start_yaw, self.blocked_for = 0.0, least, yaw, 0.0
                return self._straight_on(yaw)
            if self.blocked_for < cfg.nudge_after:
                return waypoints
            self.turning = not self.straight(waypoints)
            passing = self.blocked_for >= cfg.pass_after
            self.reach = cfg.pass_max if passing else cfg.nudge_max
            if self.turning:
                lean = 1.0 if y >= 0 else -1.0
                sides = (lean, -lean)
            else:  # the overtaking side, and the other one only for a pass
                sides = (cfg.pass_side, -cfg.pass_side) if passing else (cfg.pass_side,)
            self.start_yaw = yaw
        else:
            sides = (self.side,)
        ahead = waypoints if self.turning else self._straight_on(yaw)  # in a turn the learnt plan itself, shifted
        steps = int(round(self.reach / self.STEP))
        ks = range(0 if self.left is not None else 1, steps + 1)
        # in a turn the least offset on either side; straight on, all of the first side first
        order = [(k, side) for k in ks for side in sides] if self.turning else [(k, side) for side in sides for k in ks]
        for ramp in self.RAMPS * cfg.aim_distance:  # the gentlest first; steeper where the car would lag it
            for k, side in order:
                offset = side * min(k + self.MARGIN, steps) * self.STEP if k else 0.0
                if (self.clear(shifted(ahead, side * k * self.STEP, ramp), static)
                        and self.driven_clear(shifted(ahead, offset, ramp), static)):
                    if self.left is None:
                        self.left, self.side = cfg.nudge_clear + cfg.collision_buffer[0], side
                    self.offset = offset
                    return shifted(ahead, self.offset, ramp)
        if self.left is not None and speed >= cfg.brake_speed:  # nothing frees it now: the widest, and
            self.offset = self.side * steps * self.STEP  # the safety program brakes
            return shifted(ahead, self.offset, cfg.aim_distance)
        self.left = None  # standing with its side shut: a fresh nudge looks again, at once if it never moved
        return waypoints

    def _count_stand(self, standing: bool, dt: float, held: bool) -> None:
        """`blocked_for` on by dt s while `standing` (not while a red light holds the car), else 0."""
        self.blocked_for = self.blocked_for + (0.0 if held else dt) if standing else 0.0

    def _straight_on(self, yaw: float | None) -> np.ndarray:
        """Straight on along the heading it had when it began (by the compass; without one,
        where the car points now), 1 m apart, in the car's frame now."""
        if yaw is None or self.start_yaw is None:
            return self.ahead
        turned = wrap_angle(yaw - self.start_yaw)
        return self.ahead[:, :1] * np.array([[math.cos(turned), -math.sin(turned)]])


@dataclass
class Control:
    """steer in [-1, 1] (+ left), throttle and brake in [0, 1]; speeds m/s, distances m.

    reason: why the controller chose it: 'cruise', 'plan_stop' (the plan itself stops),
    'red_light', 'stop_sign', 'obstacle' (an agent's or a static obstacle's free distance
    caps the speed),
    'emergency' (no safe speed within a_max: full brake), 'nudge' (driving straight on,
    shifted sideways past a static obstacle, `Nudge`). The target speed is also kept
    within a_max * t of the current speed, as the safety program demands.
    """

    steer: float
    throttle: float
    brake: float
    reason: str
    target_speed: float
    desired_speed: float
    safe_speed: float | None
    s1: float
    s2: float


class Controller:
    """step(waypoints, speed, traffic, tracks, stamp, static) -> Control. One per vehicle (PID state)."""

    def __init__(self, cfg: ControllerConfig):
        self.cfg = cfg
        self.turn = PID(*cfg.turn_pid, cfg.pid_window)
        self.speed = PID(*cfg.speed_pid, cfg.pid_window)
        self.reset()

    def reset(self) -> None:
        self.turn.reset()
        self.speed.reset()
        self.nudge = Nudge(self.cfg)
        cfg = self.cfg
        self.side_memory = SideMemory(cfg.side_band, cfg.ego_size, STANDING)
        self.red_light = Held(cfg.signal_hold, cfg.red_light_threshold, cfg.signal_release * cfg.red_light_threshold,
                              cfg.signal_drop)
        self.stop_sign = Held(cfg.signal_hold, cfg.stop_sign_threshold)
        self.stopped_since: int | None = None
        self.stop_sign_pending = False  # seen and not yet stood for
        self.stop_sign_cleared = False
        self.stop_sign_peak = 0.0  # the highest stop sign output since the pending stop began
        self.stop_sign_under: int | None = None  # stamp (ns) from which an unconfirmed stop's output is under it
        self.stop_left: float | None = None  # metres still to go while a light or sign stops the car
        self.stood_stopping: int | None = None  # stamp (ns) at which the car last stood for one
        self.red_stand_since: int | None = None  # stamp (ns) from which the car has stood for a red light
        self.patience_since: int | None = None  # stamp (ns) of the stand that red_light_patience counts from
        self.red_recent: deque[tuple[int, float]] = deque()  # (stamp ns, output) of its last patience_window s
        self.moved_off: float | None = None  # m driven since the car moved off from a stand for a red light
        self.let_go: int | None = None  # stamp (ns) at which a stop for a red light last ended with the car standing
        self.rolled_stop: tuple[float, float] | None = None  # (m to go, m on): a red light's stop ended rolling
        self.red_on = False  # whether the red light output held at the last step
        self.creep_stand = False  # a creep's stop (`_after_stand`) that came as the car moved off holds it
        self.creep_far_since: int | None = None  # stamp (ns) from which its plan has reached creep_plan m
        self.creep_low = math.inf  # the lowest red light output read standing in that stand
        self.creep_up_since: int | None = None  # stamp (ns) from which it has been creep_margin over that
        self.stamp: int | None = None

    def step(self, waypoints: np.ndarray, speed: float, traffic: np.ndarray, tracks: Tracks | None,
             stamp: int, static: np.ndarray | None = None, yaw: float | None = None) -> Control:
        """waypoints (W, 2) m ego frame, 0.5 s apart (cfg.waypoint_dt); speed m/s;
        traffic (3,) probabilities (red light, stop sign, junction); tracks from the tracker;
        static: obstacle points (N, 2) m in the ego frame that stay where they are; those
        behind the ego's centre are left out; yaw: the compass (rad, world), which a nudge
        keeps to (`Nudge`)."""
        cfg = self.cfg
        waypoints = np.asarray(waypoints, dtype=float)
        if waypoints.ndim != 2 or waypoints.shape[0] < 2 or waypoints.shape[1] != 2:
            raise ValueError(f"waypoints of shape {waypoints.shape}: expected (W >= 2, 2)")
        if not np.all(np.isfinite(waypoints)) or not math.isfinite(speed):
            raise ValueError("waypoints or speed hold NaN or infinite values")
        if yaw is not None and not math.isfinite(yaw):
            raise ValueError(f"yaw={yaw}: expected a finite compass heading in rad, or None")
        speed = max(speed, 0.0)
        desired = float(np.linalg.norm(waypoints[1] - waypoints[0])) / cfg.waypoint_dt

        fixed = np.zeros((0, 2)) if static is None else np.asarray(static, dtype=float).reshape(-1, 2)
        fixed = fixed[fixed[:, 0] > 0]  # the car does not back into what stands behind its centre
        beside = self.side_memory.update(fixed, speed, yaw, stamp)  # with what it saw there and sees no more
        dt = 0.0 if self.stamp is None else (stamp - self.stamp) * 1e-9
        reach = float(np.linalg.norm(waypoints[-1]))
        red_light = self._red_light(traffic[0], speed, stamp, dt, reach)
        after_stand = self._after_stand(red_light, speed, dt)
        if self._creep_goes(red_light, after_stand, float(traffic[0]), speed, stamp, reach):
            after_stand = "gone_on"
        red_light = red_light and after_stand != "gone_on"
        waypoints = self.nudge.step(waypoints, speed, fixed, dt, yaw, held=red_light)
        nudging = self.nudge.active
        samples = path_samples(waypoints, cfg.sweep_step, cfg.sweep_distance)
        s1 = s2 = static_free(samples, fixed, cfg)
        if nudging:  # the car lags a nudge's plan: sweep the path it drives on it too
            samples = driven(waypoints, cfg.nudge_speed, cfg)
            s1 = s2 = min(s1, static_free(samples, fixed, cfg))
        if tracks is not None and len(tracks):
            now = tracks.boxes
            later = tracks.predicted_boxes()
            later = later[:, ~meets_standing(later, cfg)]
            s1 = min(s1, free_distance(samples, np.vstack([now, later[0]]), cfg.collision_buffer))
            s2 = min(s2, free_distance(samples, np.vstack([now, *later]), cfg.collision_buffer))
        v_safe = safe_speed(speed, s1, s2, cfg)

        floor = cfg.commit_speed if after_stand == "gone_on" else 0.0  # past the line: clear it before red
        target, reason = min(max(desired, floor), cfg.max_speed), "cruise"
        if nudging:
            target, reason = min(target, cfg.nudge_speed), "nudge"
        if target < cfg.brake_speed:
            reason = "plan_stop"
        if v_safe is None:
            target, reason = 0.0, "emergency"
        else:
            v_free = safe_speed(speed, math.inf, math.inf, cfg)  # a_max and v_max alone
            if v_safe < min(target, v_free) - 1e-6:
                reason = "obstacle"
            target = min(target, v_safe)
            if speed < cfg.brake_speed and s1 < cfg.start_gap and target >= cfg.brake_speed:
                target, reason = 0.0, "obstacle"  # no pulses at the gap's edge
        sign_seen = self.stop_sign.step(traffic[1], stamp)
        stop = "stop_sign" if self._stop_sign(sign_seen, float(traffic[1]), speed, stamp) else None
        if red_light:
            stop = "red_light"
        if stop:
            first = cfg.stop_distance
            if stop == "red_light":  # a creep's stop stands the car again at once
                first = speed ** 2 / (2 * cfg.stop_decel) if after_stand == "creep" else cfg.light_stop_distance
            target, reason = min(target, self._stop_ramp(speed, dt, stamp, first, stop)), stop
        else:
            self.stop_left = None
        self.stamp = stamp

        # standing with a stop plan, the plan's direction is noise (its points lie within
        # centimetres of the car) and so is the measured speed: do not steer
        moving = speed > cfg.brake_speed or target > cfg.brake_speed
        steer = self._steer(waypoints, speed) if moving else 0.0
        if cfg.steering == "pid":
            steer = float(np.clip(self.turn.step(steer), -1.0, 1.0))
        left, right = steer_limits(beside, cfg.ego_size[1], cfg.side_margin, cfg.wheelbase,
                                   math.radians(cfg.max_steer_angle))
        steer = min(max(steer, -right), left)  # the inner side does not sweep into what stands beside it
        brake = target < cfg.brake_speed or speed > cfg.brake_ratio * target
        delta = float(np.clip(target - speed, 0.0, cfg.max_speed_delta))
        throttle = 0.0 if brake else float(np.clip(self.speed.step(delta), 0.0, cfg.max_throttle))
        return Control(steer, throttle, 1.0 if brake else 0.0, reason, target, desired, v_safe, s1, s2)

    def _steer(self, waypoints: np.ndarray, speed: float) -> float:
        """Pure pursuit's steer in [-1, 1] toward the plan's aim points (every sweep_step
        from the look-ahead to aim_span times it, the median of their curvatures); for
        'pid', the angle to the point aim_distance along divided by 90 degrees (the turn
        PID's error)."""
        cfg = self.cfg
        if cfg.steering == "pid":
            aim = path_samples(waypoints, cfg.aim_distance, cfg.aim_distance)[-1, :2]
            return math.atan2(aim[1], aim[0]) / (math.pi / 2)
        look = max(cfg.aim_distance, cfg.aim_time * speed)
        samples = path_samples(waypoints, cfg.sweep_step, cfg.aim_span * look)
        aim = samples[samples[:, 3] > look - cfg.sweep_step, :2]  # from the last sample within the look-ahead
        return pure_pursuit(aim, cfg.wheelbase, math.radians(cfg.max_steer_angle))

    def _stop_ramp(self, speed: float, dt: float, stamp: int, first: float,
                   stop: Literal["red_light", "stop_sign"]) -> float:
        """The most target speed (m/s) while stopping: the speed from which stop_decel stops
        the car in the distance still to go, at the first stopping step `first` (m) or, for
        a stop within creep_window s of standing for one or a red light's with
        `light_stop_expert`, the least of it and the distance the expert's stop from this speed
        takes (see the module docstring), less what the car has driven since, and none once the
        car stands (< STANDING m/s): a car its plan stopped at the line, with metres of the
        distance left, rolled over the line at a red light (`long10` route 3). For a stop sign
        a stand with more than `stop_sign_slack` m still to go (`_short_of_sign`) keeps the
        distance left.

        A red light's head fires where its label begins, 10 m before a line whose light says
        stop, at any speed, and light_stop_distance's 8 m stands the car 2 m before the line
        from there; a later firing stands it that much further on. At 2.1-2.25 m/s the output
        fired 3.5 and 4.2 m before the line at green, a second before the yellow, and 8 m stood
        the car 4.5 and 3.7 m past the line with its tail short of it; standing there the
        output no longer saw the light (0.18-0.30 at red), the stop ended at red and the tail
        crossed (`long10` routes 1 and 3 of repetition 1, session 46). The expert's distance
        from those speeds, 3.3-3.5 m, ends before the line. At the speed the car comes to lights
        at, 2.4-3.7 m/s (median 3.5), it is 4.8-6.9 m: 62 firings 5.9-10.4 m out in 12 recorded
        drives (sessions 44-46) stood the car from 1.8 m past the line (13 of them past it) to
        4.3 m before it, and the expert's distance would have stood them 0.5-4.5 m before it.
        Standing 2-7 m before a line at red the output read 0.97-1.00 (the median of each
        metre), but for one stand behind a car, at 0.26-0.31.

        A red light's stop that ended before the car stood (`rolled_stop`) and fires again
        within `commit_after` m goes on from what it had left to go if that is less, but no
        shorter than a stop at stop_decel from the car's speed: on `long10` route 8 (repetition
        1, session 48) a false firing at green slowed the car to 0.4 m/s 1.3 m before the line
        and ended there, the light turned yellow, and the output fired again 0.5 m on at 1.6
        m/s. The expert's distance from that speed, 2.4 m, stood the car 1.4 m past the line,
        where the output read 0.26 at yellow and the stop ended as red came; from 1.6 m/s
        stop_decel takes 0.64 m. Of 69 firings within 10 s of a red light's stop's end in 26 timelines
        (sessions 44-48), two came after a stop that ended rolling, 0.2 and 0.6 s after it."""
        cfg = self.cfg
        if self.stop_left is None:
            since = math.inf if self.stood_stopping is None else (stamp - self.stood_stopping) * 1e-9
            expert_cap = since <= cfg.creep_window or (stop == "red_light" and cfg.light_stop_expert)
            expert = (speed + cfg.stop_margin) ** 2 / (2 * cfg.stop_decel)
            self.stop_left = min(first, expert) if expert_cap else first
            if stop == "red_light" and self.rolled_stop is not None:
                left, driven = self.rolled_stop
                self.stop_left = min(self.stop_left, max(speed ** 2 / (2 * cfg.stop_decel), left - driven))
                self.rolled_stop = None
        else:
            self.stop_left = max(0.0, self.stop_left - speed * dt)
        if speed < STANDING and not (stop == "stop_sign" and self._short_of_sign()):
            self.stop_left = 0.0
            self.stood_stopping = stamp
        return math.sqrt(2 * cfg.stop_decel * self.stop_left)

    def _short_of_sign(self) -> bool:
        """Whether the car stands short of a stop sign's line: with more than `stop_sign_slack` m
        of the stop still to go. The stop sign head fires where the sign looks near, not where
        the expert's stop from the car's speed would begin: at the 58 firings for stop signs in
        13 recorded `long10` drives (sessions 37-41), the car's front was 7.0-9.2 m before the
        line (median 7.7) at 1.5-3.2 m/s, and 55 stands at the end of the ramp's
        `stop_distance` (8 m) were from 1.1 m before the line to 0.9 m past it. The stop zone
        ends 3.7 m before the line for the front (6 m for the centre), and for those firings a
        stand counts only within 1.0-3.2 m of the line. Reckoned from the expert's stop at the
        car's speed ((v + stop_margin)^2 / (2 stop_decel), 3.6 m at 2.3 m/s), a stand for a
        crossing car 2.6 m after a firing 7.4 m out counted, and the car crept on through the
        zone and ran the sign (`long10` route 4, repetition 3, session 41, the whole-car
        retune). On route 5 (session 18) the learnt plan stood the car 5.6 m before the line,
        the stand counted, and the car crept on through the junction with the output at
        0.72-0.99."""
        return self.stop_left is not None and self.stop_left > self.cfg.stop_sign_slack

    def _red_light(self, p: float, speed: float, stamp: int, dt: float, reach: float) -> bool:
        """Whether the red light output `p` stops the car (`Held`); `reach`: how far ahead the
        learnt plan ends (m). Once the car has stood for it `red_light_patience` s, longer than any
        red phase, a fall to `patience_drop` of the highest it read ends the stop, and so does any
        fall while the plan reaches `patience_plan` m (below). Standing at `long10` route 0's first
        light, 0.7 m back, `a9e04aef` read 1.00 at red and 0.86-0.88 at green, over signal_drop's
        0.60 of then, and the car stood there until the route was declared blocked (session 17). A reading
        more than `patience_margin` over the lowest of the last `patience_window` s (a rise: the
        light turned yellow or red) does not end it: standing 0.7 m back at `long10` route 4's
        light, it read 0.92-0.93 at red, 0.75-0.79 at green and 0.89 at yellow, the car went on at
        yellow, stood again past the line at red and entered on red (session 21). The lowest of the
        whole stand was not the measure: at route 0's first light the car stood at green reading
        0.79-0.83, and later greens' 0.87 never ended the stop (session 22). A creep's stand
        (`_after_stand`) counts the patience from the stand before it: at route 1's light 4037
        (session 26) the output ended a stand at green, fired again 0.3 m on at 0.53 and read 0.47
        standing there; 20 s counted anew outlasted the green, and the car stood until the next one,
        about 25 s lost. Driven so (session 27), that stop ended at green, but 0.1 m on the output
        rose to 0.61-0.69, another creep's stop whose rise over 0.47 held it (as a light turning
        yellow would) through that green.

        The nearer the line, the less the output tells green from red, and the more the plan
        does: standing 0.5-0.6 m before a line it read 0.98-1.00 at red and 0.74-0.85 at green,
        where the plan ended 1.2-2.4 m ahead at red, 3.8-4.5 m at yellow and 9.8-10.1 m at
        green (`make demo`'s `smoke_0` on an AMD EPYC, and `long10` route 7's light at
        junction 30 driven alone, session 30); on route 7 itself (session 29) the output read
        0.95-0.96 at green, over patience_drop of its 1.00, the plan ended 11 m ahead, and
        the car stood through six greens until the route was declared blocked. 1.5 m back
        the plan ended 8.3-8.6 m ahead in the first seconds of a stand at red, hence the
        patience before it counts."""
        cfg = self.cfg
        if self.red_stand_since is not None:
            if (stamp - self.patience_since) * 1e-9 >= cfg.red_light_patience:
                rising = self._rising(p, cfg.patience_margin)
                going = 0 < cfg.patience_plan <= reach and not rising
                # until the output falls under its release (the light is behind)
                self.red_light.relax(1.0 if going else cfg.signal_drop if rising else cfg.patience_drop)
            self.red_recent.append((stamp, p))
            while (stamp - self.red_recent[0][0]) * 1e-9 > cfg.patience_window:
                self.red_recent.popleft()
        if self.rolled_stop is not None:
            left, driven = self.rolled_stop[0], self.rolled_stop[1] + speed * dt
            self.rolled_stop = (left, driven) if driven < cfg.commit_after else None
        on = self.red_light.step(p, stamp)
        if not on and self.red_stand_since is not None:
            self.moved_off, self.let_go = 0.0, stamp  # the stop ended: the car goes on
        elif not on and self.red_on and self.stop_left is not None:
            self.rolled_stop = (self.stop_left, 0.0)  # it ended before the car stood (`_stop_ramp`)
        self.red_on = on
        if not on or speed >= cfg.brake_speed:
            self.red_stand_since = None
            self.red_recent.clear()
        elif self.red_stand_since is None:
            self.red_stand_since = stamp
            self.patience_since = stamp if self.patience_since is None else self.patience_since
            self.red_recent.append((stamp, p))
        return on

    def _after_stand(self, held: bool, speed: float, dt: float) -> Literal["creep", "gone_on"] | None:
        """What a red light output that holds (`held`) means after the car moved off from a stand
        for a red light: "creep" (a firing within `commit_after` m: the car stands again at
        once, at stop_decel), "gone_on" (from there until it has driven `commit_span` m and the
        output is off: it has gone on past the line and does not stop for that output), or None
        (no such stand, or `commit_span` 0).

        A stop that begins past the line stands the car in the crosswalk, and once the light is
        red its tail is on the line, which the leaderboard counts: on `long10` route 5 (session
        24) the output held the car 0.3 m before the line at green, it moved off, the light
        turned yellow 2.7 m on (its front 2.4 m past the line), the output read 0.70 and stood it
        4.7 m past the line, and the light turned red 3 s later with its tail on the line. On
        route 1 (session 25) it had stood 0.9 m before the line, and a yellow firing 1-1.5 m on
        did the same with commit_after at 2 m. False firings at green 1-1.3 m on stood the car
        0.5-3.6 m past the line on routes 1, 5, 8 and 9 (replays, session 26), where the output
        reads the light poorly. commit_after is less than those, and more than the 0.2 m after
        which the output fired again at red on route 2, where it had ended a stand 0.6 m before
        the line. A creep's stop used to run the expert's distance from that speed
        (`creep_window`): on route 8 (session 25) the car, standing 1.7 m past the line at
        yellow, moved off, the light turned red 0.3 m on, and that stop rolled it 1.5 m further
        while the output read 0.86-0.97; there the output sagged, and the car crept on until
        its tail crossed the line. Gone on, the car keeps at least `commit_speed` where the plan
        would go slower: the plan reads the light too, and on route 1, repetition 2 (session
        33) it crawled at 0.7 m/s from the yellow, the car's front 1.7 m past the line, and the
        light turned red 3 s later with the tail on it.

        The patience of a stand (`_red_light`) carries over to the next only through a creep's
        stop: with the output off and no stand to creep from, or once the car has driven
        commit_after m, a stand is one of its own."""
        cfg = self.cfg
        if self.moved_off is None or cfg.commit_span == 0:
            if not held:
                self.patience_since = self.red_stand_since
            return None
        before, self.moved_off = self.moved_off, self.moved_off + speed * dt
        if held and self.moved_off < cfg.commit_after:
            self.moved_off = None
            return "creep"
        if before < cfg.commit_after <= self.moved_off:
            self.patience_since = self.red_stand_since
        if self.moved_off >= cfg.commit_span and not held:
            self.moved_off = None
            return None
        return "gone_on" if self.moved_off >= cfg.commit_after else None

    def _rising(self, p: float, margin: float) -> bool:
        """Whether the red light output `p` is more than `margin` over the lowest it read standing
        in the last `patience_window` s (`_red_light`): the light turned yellow or red."""
        return bool(self.red_recent) and p > min(q for _, q in self.red_recent) + margin

    def _creep_goes(self, held: bool, after_stand: str | None, p: float, speed: float, stamp: int,
                    reach: float) -> bool:
        """Whether a creep's stand (`_after_stand`) ends now with the car gone on past the line:
        standing with the output `p` no more than `creep_margin` over its lowest (`_rising`),
        the learnt plan has ended `reach` >= `creep_plan` m ahead for `signal_hold` s, and the
        light has not turned since the stand began (`_light_turned`). The stand
        before the creep ended at green; the output fired again as the car moved off, and
        standing, the world looks the same from frame to frame, and so does the output: no fall
        ends the stop, and the patience counted from the stand at red ran out only after the
        next yellow. In nine recorded `long10` drives (sessions 44-45, `b03898fc`) nine such
        stands at green lasted 23-27 s, through the yellow and the red, with the output at
        0.27-0.79 and the plan ending 10.8-12.9 m ahead. In the seven creeps' stands at red or
        yellow it ended 0.5-9.6 m ahead, but for 0.6 s at 10.3 m as route 6's light turned
        yellow, and at patience_plan's 9 m two of them would have gone on (1.0 m past the line
        at red, route 4; at yellow, repetition 1's route 0). A plan that reaches far for a frame
        or two (11.2 m as a creep began at red, route 2 of repetition 1, then 5.1 m) is the
        reason for the hold. Those creeps fired 0.2-0.9 s after the stand before ended, and only
        a firing within `signal_hold` s of it counts: a car that stood on at green, a walker at
        its front 1.9 m past the line (route 0, session 44), read 0.62-0.86 at the yellow 8 s
        later with its plan ending 12-13 m ahead. The margin is not the patience's 0.05: at
        green the output drifts and flickers by more (0.63 to 0.67-0.68 over 3 s standing 3.7 m
        back, repetition 1's route 3, session 47, where the car stood through the yellow and the
        red), and at a yellow it rose 0.19-0.29 in the stands of sessions 44-47; stepping this
        rule over the 71 creep stands of 23 timelines (0.1 s rows, sessions 44-48), 0.15 sent no
        car on at yellow or red, and 0.20 one, 2.4 m past the line.
        """
        cfg = self.cfg
        if after_stand == "creep":
            self.creep_stand = (stamp - self.let_go) * 1e-9 <= cfg.signal_hold
            self.creep_low, self.creep_up_since = math.inf, None
        self.creep_stand = held and self.creep_stand and not self._light_turned(p, speed, stamp)
        far = (self.creep_stand and 0 < cfg.creep_plan <= reach and speed < cfg.brake_speed
               and not self._rising(p, cfg.creep_margin))
        if not far:
            self.creep_far_since = None
            return False
        self.creep_far_since = stamp if self.creep_far_since is None else self.creep_far_since
        if (stamp - self.creep_far_since) * 1e-9 < cfg.signal_hold:
            return False
        self.creep_stand, self.creep_far_since = False, None
        self.moved_off = cfg.commit_after  # `_after_stand`: gone on from here
        return True

    def _light_turned(self, p: float, speed: float, stamp: int) -> bool:
        """Whether the red light output `p` of a creep's stand (`_creep_goes`) has been more than
        `creep_margin` over the lowest it read standing there for `signal_hold` s: the light turned
        yellow or red, and from then on the stand is one for the light like any other. Without
        this, once the rise was older than `patience_window` s the readings at red were the
        lowest of the window, and a plan that reaches far at red (11.8 m standing 3.7 m back
        with the output at 0.77, `long10` route 6, session 48) would send the car on."""
        if speed >= self.cfg.brake_speed:
            return False
        self.creep_low = min(self.creep_low, p)
        if p <= self.creep_low + self.cfg.creep_margin:
            self.creep_up_since = None
            return False
        self.creep_up_since = stamp if self.creep_up_since is None else self.creep_up_since
        return (stamp - self.creep_up_since) * 1e-9 >= self.cfg.signal_hold

    def _stop_sign(self, seen: bool, p: float, speed: float, stamp: int) -> bool:
        """True while the ego must still stop for a stop sign: from when it is first seen
        (held, `Held`) until the car has stood (< STANDING m/s) for `stop_sign_hold` s, seen
        or not meanwhile, not short of the line (`_short_of_sign`); then that sign is cleared
        until it is out of view (not seen). A glimpse is not a sign: a stop whose output `p`
        falls under its threshold before it has once reached `stop_sign_confirm` is dropped,
        until the output fires again; one that falls for less than `stop_sign_glimpse` s is
        the same firing (a frame at 0.24 amid 0.28 and 0.52 at route 2's sign at 154.45 s). In
        session 43's drives of `long10` routes 1, 2, 5 and 6 (repetition 3, `b03898fc`), each
        of the 29 firings 7.0-8.1 m before a stop sign's line read 0.99-1.00 within its run
        (two came a frame after a first one at 0.25-0.28); the 13 at six junctions with no
        sign or at green read 0.25-0.58 for at most 0.8 s, and five of them stood the car
        1.5 s with its front 2.9-6.0 m inside the junction (route 1 at 39.8 and 213.5 s,
        route 2 at 249.6 and 405.4 s, route 5 at 357.4 s)."""
        cfg = self.cfg
        if not seen:
            self.stop_sign_cleared = False
        elif not self.stop_sign_cleared and not self.stop_sign_pending and p >= cfg.stop_sign_threshold:
            self.stop_sign_pending, self.stop_sign_peak, self.stop_sign_under = True, 0.0, None
        if not self.stop_sign_pending:
            return False
        self.stop_sign_peak = max(self.stop_sign_peak, p)
        if self.stop_sign_peak < cfg.stop_sign_confirm:
            if p >= cfg.stop_sign_threshold:
                self.stop_sign_under = None
            elif self.stop_sign_under is None:
                self.stop_sign_under = stamp
            if self.stop_sign_under is not None and (stamp - self.stop_sign_under) * 1e-9 >= cfg.stop_sign_glimpse:
                self.stop_sign_pending, self.stopped_since = False, None
                return False
        if speed >= STANDING or self._short_of_sign():
            self.stopped_since = None
            return True
        self.stopped_since = stamp if self.stopped_since is None else self.stopped_since
        if (stamp - self.stopped_since) * 1e-9 >= self.cfg.stop_sign_hold:
            self.stop_sign_pending, self.stop_sign_cleared, self.stopped_since = False, True, None
            return False
        return True
