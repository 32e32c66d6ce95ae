"""A recorded drive step by step, as text (`m2da-mcap timeline`): what the car did, and why.

    m2da-mcap timeline drive.mcap --from 90 --to 130 --every 0.5

One line every `--every` s of simulated time: the car on its route (distance along it, m;
offset from it, m, + left; heading against it, degrees, + turned left of it) and its speed
(m/s); the controller's reason and target speed (m/s); the traffic head's red light, stop
sign and junction outputs; the next junction ahead on the route: the distance from the
front bumper to its stop line (m; negative past the line; `mcap_lights.bumper_to_line`) and
what controls it there (its light's state for the ego's road, 'stop', or 'none'; '-' in a
junction); the target point and the plan's last waypoint (m, ego frame) and the route
command. Infractions are printed
where they happened. A drive without a model's answers (the expert's) has '-' there.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator

import numpy as np

from m2da.geometry import wrap_angle

from .mcap_lights import bumper_to_line, ego_pose, episode_of, junction_at
from .mcap_tool import Drive, RecordingError

TIMELINE_TOPICS = ("truth/ego_pose", "events/infraction", "/state", "/control", "/traffic", "/plan")
HEADER = (f"{'t s':>8} {'route m':>8} {'off m':>6} {'head':>6} {'v m/s':>5}  {'reason':<10} {'target':>6} "
          f"{'red':>5} {'stop':>5} {'junc':>5} {'line m':>7} {'there':<7} {'target point':>14} "
          f"{'plan end':>14}  command")


def _json(drive: Drive, suffix: str, stamp: int) -> dict:
    data = drive.at(suffix, stamp)
    return json.loads(data) if data is not None else {}


def _xy(point) -> str:
    return f"({point[0]:5.1f},{point[1]:+6.1f})" if point is not None else f"{'-':>14}"


def timeline(drive: Drive, start: float = 0.0, end: float = math.inf, every: float = 0.5) -> Iterator[str]:
    """The lines of `m2da-mcap timeline` for simulated times start..end (s), the header first."""
    if every <= 0:
        raise RecordingError(f"--every {every}: expected a positive number of seconds")
    episode = episode_of(drive)
    poses = drive.ego_poses()
    town, route = episode.town, episode.route
    s, points = route.s, route.points
    tangent = np.gradient(points, axis=0)
    half_length = episode.world.ego_params.length / 2
    events = sorted(drive.messages.get("events/infraction", []))
    yield HEADER
    last = -math.inf
    for stamp, data in poses:
        t = stamp * 1e-9
        while events and events[0][0] <= stamp:
            event = json.loads(events.pop(0)[1])
            if t >= start:
                yield f"{t:8.2f} INFRACTION {event.get('kind')}: {event.get('text')}"
        if t < start - 1e-6 or t - last < every - 1e-6:
            continue
        if t > end + 1e-6:
            break
        last = t
        x, y, yaw = ego_pose(data)
        k = int(np.argmin(np.hypot(points[:, 0] - x, points[:, 1] - y)))
        direction = tangent[k] / (np.linalg.norm(tangent[k]) + 1e-9)
        offset = float(direction[0] * (y - points[k, 1]) - direction[1] * (x - points[k, 0]))
        along = float(s[k] + direction[0] * (x - points[k, 0]) + direction[1] * (y - points[k, 1]))
        heading = math.degrees(wrap_angle(yaw - math.atan2(direction[1], direction[0])))
        entry = route.next_approach(k)
        line, there = math.nan, "-"
        if entry is not None:
            lane, junction = junction_at(town, route, entry)
            line = bumper_to_line(route, k, entry, lane, (x, y, yaw), half_length)
            there = "none" if junction is None else \
                junction.light_state(lane.road, t) if junction.control == "lights" else junction.control
        state, control = _json(drive, "/state", stamp), _json(drive, "/control", stamp)
        traffic, plan = _json(drive, "/traffic", stamp), _json(drive, "/plan", stamp)
        waypoints = plan.get("waypoints")
        probs = " ".join(f"{traffic[n]:5.2f}" if n in traffic else f"{'-':>5}"
                         for n in ("red_light", "stop_sign", "junction"))
        target = control.get("target_speed")
        yield (f"{t:8.2f} {along:8.1f} {offset:+6.2f} {heading:+6.1f} {state.get('speed', math.nan):5.2f}  "
               f"{control.get('reason', '-'):<10} {target if target is not None else math.nan:6.2f} {probs} "
               f"{line:7.1f} {there:<7} {_xy(state.get('target_point'))} "
               f"{_xy(waypoints[-1] if waypoints else None)}  {state.get('command', '-')}")
