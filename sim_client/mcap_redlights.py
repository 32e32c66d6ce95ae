"""A recorded drive's red lights under the scorer's rule now (`m2da-mcap redlights`).

    m2da-mcap redlights drive.mcap [more.mcap ...]

The rule changed in session 24: a light counts where the car's tail crosses its stop line on
red, as the leaderboard's (`world.red_light_crossed`); it counted where the car's centre
entered the junction on red. This steps the rule over the recorded ego poses (`truth/ego_pose`,
one a step, stamped with the time the scorer saw that pose) in the town the recording names,
beside the red lights its scorer counted (`events/infraction`), and gives the driving score
of the recorded result (`results/route`) with the rule's count (each red light x0.70,
`scoring.PENALTY`) instead of the recorded one.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass

from .mcap_lights import episode_of
from .mcap_timeline import ego_pose
from .mcap_tool import Drive, RecordingError
from .scoring import PENALTY
from .world import red_light_crossed

REDLIGHT_TOPICS = ("truth/ego_pose", "events/infraction", "results/route")  # all it reads of a drive


@dataclass
class RedLights:
    """One drive's red lights: (s, text) as recorded, (s, light id) under the rule now, and
    the recorded (DS, RC) and the DS with the rule's count, where the drive has a result."""

    recorded: list[tuple[float, str]]
    now: list[tuple[float, int]]
    scores: tuple[float, float] | None
    rescored: float | None


def red_lights(drive: Drive) -> RedLights:
    episode = episode_of(drive)
    poses = drive.messages.get("truth/ego_pose", [])
    if not poses:
        raise RecordingError(f"recording {str(drive.path)!r} has no truth/ego_pose")
    length, last, now = episode.world.ego_params.length, None, []
    for stamp, data in poses:
        light = red_light_crossed(episode.town, ego_pose(data), length, stamp * 1e-9)
        if light is not None and light != last:  # once a light in a row, as the world counts
            now.append((stamp * 1e-9, light))
            last = light
    events = [(t, json.loads(data)) for t, data in drive.messages.get("events/infraction", [])]
    recorded = [(t * 1e-9, e["text"]) for t, e in events if e["kind"] == "red_light"]
    result = drive.last_json("results/route")
    if result is None:
        return RedLights(recorded, now, None, None)
    scores = result["record"]["scores"]
    ds, rc = scores["score_composed"], scores["score_route"]
    penalty = scores["score_penalty"] / PENALTY["red_light"] ** len(recorded) * PENALTY["red_light"] ** len(now)
    return RedLights(recorded, now, (ds, rc), rc * penalty)


def redlight_lines(drive: Drive) -> Iterator[str]:
    """The lines `m2da-mcap redlights` prints for one drive."""
    r = red_lights(drive)
    yield f"{drive.path}: {len(r.recorded)} red light(s) recorded, {len(r.now)} under the rule now"
    for t, text in r.recorded:
        yield f"  recorded {t:8.2f} s  {text}"
    for t, light in r.now:
        yield f"  now      {t:8.2f} s  light {light}"
    if r.scores is not None:
        yield f"  DS {r.scores[0]:.1f} recorded (RC {r.scores[1]:.1f}), {r.rescored:.1f} with the rule now"
    else:
        yield "  no results/route: the drive did not finish"
