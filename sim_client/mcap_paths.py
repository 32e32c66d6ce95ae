"""The paths recorded drives took along their route, drawn over it as one PNG (`m2da-mcap paths`).

    m2da-mcap paths pid.mcap pursuit.mcap --label "turn PID" --label "pure pursuit" --out paths.png

Every file must hold the same route (`truth/route`). Each drive is its ego's true positions
(`truth/ego_pose`); its infractions (`events/infraction`) are marked where the ego was when
the scorer counted them, and where it ended.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

from .mcap_tool import Drive, RecordingError

PATH_TOPICS = ("truth/ego_pose", "truth/route", "events/infraction")  # all a figure reads of a drive
COLOURS = ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:brown")


def driven_path(drive: Drive) -> tuple[np.ndarray, np.ndarray]:
    """(stamps (T,) ns, positions (T, 2) world m) of the ego, in time order."""
    messages = drive.ego_poses()
    poses = [FrameTransform.FromString(data).translation for _, data in messages]
    return np.array([t for t, _ in messages]), np.array([[p.x, p.y] for p in poses])


def route_of(drive: Drive) -> tuple[str, np.ndarray]:
    """The route's id and its points (N, 2) world m."""
    route = drive.last_json("truth/route")
    if route is None:
        raise RecordingError(f"recording {str(drive.path)!r} has no truth/route")
    return route["route_id"], np.asarray(route["points"], dtype=float).reshape(-1, 2)


def infractions(drive: Drive) -> list[tuple[int, str]]:
    """(stamp ns, kind) of each infraction the scorer counted."""
    return [(t, json.loads(data)["kind"]) for t, data in drive.messages.get("events/infraction", [])]


def paths_figure(drives: list[Drive], labels: list[str], out: Path) -> None:
    """Write the route and every drive's path on it (world frame, metres) to `out` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if len(labels) != len(drives):
        raise ValueError(f"{len(labels)} labels for {len(drives)} recordings: give one --label per file, or none")
    routes = [route_of(d) for d in drives]
    if len({route_id for route_id, _ in routes}) > 1:
        raise RecordingError("the recordings drive different routes: "
                             + ", ".join(f"{d.path.name}: {r}" for d, (r, _) in zip(drives, routes)))
    route_id, route = routes[0]
    driven = [driven_path(d) for d in drives]
    extent = np.ptp(np.vstack([route, *(path for _, path in driven)]), axis=0) + 20.0
    fig, ax = plt.subplots(figsize=(8, float(np.clip(8 * extent[1] / extent[0], 4, 11))))
    ax.plot(route[:, 0], route[:, 1], color="0.75", lw=7, solid_capstyle="round", label=f"route {route_id}")
    ax.plot(*route[0], "k^", ms=9, label="start")
    for k, (drive, label, (stamps, path)) in enumerate(zip(drives, labels, driven)):
        colour = COLOURS[k % len(COLOURS)]
        ax.plot(path[:, 0], path[:, 1], color=colour, lw=1.6, label=label)
        ax.plot(*path[-1], "o", color=colour, ms=7, mfc="none", mew=2)
        for stamp, kind in infractions(drive):
            x, y = path[min(np.searchsorted(stamps, stamp), len(path) - 1)]
            ax.plot(x, y, "x", color=colour, ms=10, mew=2.5)
            ax.annotate(kind, (x, y), textcoords="offset points", xytext=(6, 4), fontsize=7, color=colour)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_title(f"{route_id}: driven paths (o: where each ended, x: infractions)", fontsize=10)
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
