"""How the red light output of a recorded drive met the lights it approached (`m2da-mcap lights`).

    m2da-mcap lights drive.mcap [more.mcap ...] --threshold 0.35 [--out lights.png] [--standing]

For every frame before a junction with lights on the route (the next one): the state of the light
facing the ego's lane (from the town the recording names, `route_spec`), the distance from
the front bumper to its stop line (m, `bumper_to_line`; negative: past the line, not yet in
the junction) and the model's red light probability (`<vehicle>/traffic`). Printed as a
table by state and distance; the PNG plots the probability against the distance; --standing
keeps the frames in which the car stood (under the controller's STANDING speed), where its
stops end or hold (session 30: standing at green it read a median 0.55 0-2 m before lines,
0.72 2-5 m before them). Frames in
a junction are left out: the light "ahead" there is the next junction's, which the car, in
one junction still, does not face yet (they made most of route 1's red frames 50 m or more
out that read over the threshold, session 17).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

from m2da.geometry import heading_vector

from .mcap_tool import Drive, RecordingError
from .run import make_episode
from .town import LANE_WIDTH, STOP_LINE_SETBACK

LIGHT_TOPICS = ("truth/ego_pose", "/traffic", "/state")  # all the table reads of a drive
DISTANCE_BINS = (-5.0, 0.0, 2.0, 5.0, 10.0, 15.0, 20.0, 30.0, 50.0, np.inf)  # m, bumper to stop line
STATES = ("red", "yellow", "green")


def episode_of(drive: Drive):
    """The episode (town, route, world) of the route spec the recording names."""
    spec = drive.metadata.get("route_spec", {}).get("json")
    if not spec:
        raise RecordingError(f"recording {str(drive.path)!r} has no route_spec metadata: not a simulator drive")
    return make_episode(json.loads(spec))


def junction_at(town, route, entry: int):
    """(the lane arriving, its junction or None) at route point `entry`, one of `Route.approaches`."""
    lane = town.lanes[int(route.lanes[entry - 1])]
    return lane, town.junctions[lane.end_junction] if lane.end_junction is not None else None


def ego_pose(data: bytes) -> tuple[float, float, float]:
    """A truth/ego_pose FrameTransform -> (x, y m, yaw rad) in the world frame."""
    ft = FrameTransform.FromString(data)
    q = ft.rotation
    return ft.translation.x, ft.translation.y, 2 * math.atan2(q.z, q.w)


def bumper_to_line(route, k: int, entry: int, lane, pose: tuple[float, float, float], half_length: float) -> float:
    """m from the front bumper of a car at `pose` (x, y m, yaw rad), nearest route point `k`,
    to the stop line (`STOP_LINE_SETBACK` m before the junction) of `lane`, the lane arriving
    at the junction the route enters at point `entry`; negative past the line. Along that
    line's normal where the front is on the lane or beside it (within 1.5 lane widths), the
    line the scorer's red light test counts (`Lane.stop_line`); further back, along the route.
    The route's 1 m points alone read the front 2.3 m past the line where it was 4.2 m past
    (`long10` route 8, session 24), and 4 m on where it had moved 2.8 m (route 5, session 25)."""
    x, y, yaw = pose
    front = np.array([x + half_length * math.cos(yaw), y + half_length * math.sin(yaw)])
    if np.hypot(*(lane.points - front).T).min() > 1.5 * LANE_WIDTH:
        return float(route.s[entry] - route.s[k] - half_length - STOP_LINE_SETBACK)
    line, h = lane.stop_line()
    return float((line - front) @ heading_vector(h))


def light_frames(drive: Drive) -> np.ndarray:
    """(F, 4) float: distance to the stop line (m), state index into STATES, red light
    probability, the car's speed (m/s; NaN where no state was recorded), for each frame
    outside junctions with a junction with lights still ahead on the route (the next such;
    junctions without lights on the way are passed over)."""
    episode = episode_of(drive)
    traffic = drive.topic("traffic")
    if traffic is None:
        raise RecordingError(f"recording {str(drive.path)!r} has no <vehicle>/traffic: no model answered in it")
    town, route = episode.town, episode.route
    half_length = episode.world.ego_params.length / 2
    lights = {}  # route index of an approach to lights -> (the lane arriving, the junction)
    for e in route.approaches:
        lane, junction = junction_at(town, route, int(e))
        if junction is not None and junction.control == "lights":
            lights[int(e)] = (lane, junction)
    rows = []
    for stamp, data in drive.messages[traffic]:
        pose = drive.at("truth/ego_pose", stamp)
        if pose is None:
            continue
        x, y, yaw = ego_pose(pose)
        k = int(np.argmin(np.hypot(route.points[:, 0] - x, route.points[:, 1] - y)))
        light = next((e for e in lights if e > k), None)  # entries in route order
        if light is None or route.in_junction[k]:  # in a junction the light ahead is not the next one's
            continue
        lane, junction = lights[light]
        state = junction.light_state(lane.road, stamp * 1e-9)
        distance = bumper_to_line(route, k, light, lane, (x, y, yaw), half_length)
        ego = drive.at("/state", stamp)
        speed = json.loads(ego).get("speed", math.nan) if ego is not None else math.nan
        rows.append((distance, STATES.index(state), json.loads(data)["red_light"], speed))
    return np.array(rows, float).reshape(-1, 4)


def light_table(frames: np.ndarray, threshold: float) -> list[str]:
    """Markdown rows: by light state and distance bin, frames, the 10th / 50th / 90th
    percentile of the probability and the share of frames at or over `threshold`."""
    lines = [f"| light | bumper to line (m) | frames | p10 | median | p90 | >= {threshold:g} |",
             "|---|---|---|---|---|---|---|"]
    for k, state in enumerate(STATES):
        for lo, hi in zip(DISTANCE_BINS, DISTANCE_BINS[1:]):
            p = frames[(frames[:, 1] == k) & (frames[:, 0] >= lo) & (frames[:, 0] < hi), 2]
            if len(p):
                q = np.percentile(p, [10, 50, 90])
                lines.append(f"| {state} | {lo:g} to {hi:g} | {len(p)} | {q[0]:.2f} | {q[1]:.2f} | {q[2]:.2f} | "
                             f"{np.mean(p >= threshold):.0%} |")
    return lines


def lights_figure(frames: np.ndarray, threshold: float, title: str, out: Path) -> None:
    """Red light probability against the distance to the stop line, one colour per state."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for k, (state, colour) in enumerate(zip(STATES, ("tab:red", "goldenrod", "tab:green"))):
        f = frames[frames[:, 1] == k]
        ax.scatter(f[:, 0], f[:, 2], s=6, alpha=0.35, color=colour, label=f"{state} ({len(f)} frames)")
    ax.axhline(threshold, color="0.3", ls="--", lw=1, label=f"threshold {threshold:g}")
    ax.set_xlim(DISTANCE_BINS[0], 50.0)
    ax.set_xlabel("front bumper to the stop line (m)")
    ax.set_ylabel("red light probability")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
