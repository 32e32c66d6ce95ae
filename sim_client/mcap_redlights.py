"""A recorded drive's red lights under the scorer's rule now (`m2da-mcap redlights`).

    m2da-mcap redlights drive.mcap [more.mcap ...]
    m2da-mcap redlights drive.mcap --results m2da_lite_long10.json --out rescored.json

The rule changed in session 24: a light counts where the car's tail crosses its stop line on
red, as the leaderboard's (`world.red_light_crossed`); it counted where the car's centre
entered the junction on red. This steps the rule over the recorded ego poses (`truth/ego_pose`,
one a step, stamped with the time the scorer saw that pose) in the town the recording names,
beside the red lights its scorer counted (`events/infraction`), and gives the driving score
of the recorded result (`results/route`) with the rule's count (each red light x0.70,
`scoring.PENALTY`) instead of the recorded one. With `--results`, the drive's record in that
results file (one repetition) is rewritten so, and the file scored again, for `merge_results`
and `results_table` to set beside drives scored under the rule.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Iterator
from dataclasses import dataclass

from .mcap_lights import ego_pose, episode_of
from .mcap_tool import Drive, RecordingError
from .scoring import PENALTY, results
from .world import RedLightTest

REDLIGHT_TOPICS = ("truth/ego_pose", "events/infraction", "results/route")  # all it reads of a drive


@dataclass
class RedLights:
    """One drive's red lights: (s, text) as recorded, (s, light id, x, y m) under the rule
    now, and the recorded (DS, RC) and the DS with the rule's count, where it has a result."""

    route_id: str
    recorded: list[tuple[float, str]]
    now: list[tuple[float, int, float, float]]
    scores: tuple[float, float] | None
    rescored: float | None


def red_lights(drive: Drive) -> RedLights:
    episode = episode_of(drive)
    poses = drive.ego_poses()
    length, test, now = episode.world.ego_params.length, RedLightTest(), []
    for stamp, data in poses:
        pose = ego_pose(data)
        light = test.step(episode.town, pose, length, stamp * 1e-9)
        if light is not None:
            now.append((stamp * 1e-9, light, pose[0], pose[1]))
    events = [(t, json.loads(data)) for t, data in drive.messages.get("events/infraction", [])]
    recorded = [(t * 1e-9, e["text"]) for t, e in events if e["kind"] == "red_light"]
    route_id = json.loads(drive.metadata["route_spec"]["json"])["route_id"]
    result = drive.last_json("results/route")
    if result is None:
        return RedLights(route_id, recorded, now, None, None)
    scores = result["record"]["scores"]
    ds, rc = scores["score_composed"], scores["score_route"]
    return RedLights(route_id, recorded, now, (ds, rc), rc * _penalty(scores["score_penalty"], len(recorded), len(now)))


def _penalty(penalty: float, recorded: int, now: int) -> float:
    """An infraction penalty with `now` red lights (x0.70 each) in place of `recorded`."""
    return penalty * PENALTY["red_light"] ** (now - recorded)


def redlight_lines(path, r: RedLights) -> Iterator[str]:
    """The lines `m2da-mcap redlights` prints for the drive at `path` with red lights `r`."""
    yield f"{path}: {len(r.recorded)} red light(s) recorded, {len(r.now)} under the rule now"
    for t, text in r.recorded:
        yield f"  recorded {t:8.2f} s  {text}"
    for t, light, _, _ in r.now:
        yield f"  now      {t:8.2f} s  light {light}"
    if r.scores is not None:
        yield f"  DS {r.scores[0]:.1f} recorded (RC {r.scores[1]:.1f}), {r.rescored:.1f} with the rule now"
    else:
        yield "  no results/route: the drive did not finish"


def rescore_results(results_file: dict, lights: RedLights) -> dict:
    """`results_file` (one repetition) with the drive's route's record counting the red lights
    `lights.now` in the scorer's words, its penalty and DS so, and the file scored again."""
    route_id = lights.route_id
    if results_file["repetitions"]["count"] != 1:
        raise RecordingError(f"--results of {results_file['repetitions']['count']} repetitions: expected one")
    records = results_file["_checkpoint"]["records"]
    mine = [r for r in records if r["route_id"] == route_id]
    if len(mine) != 1:
        raise RecordingError(f"--results holds {len(mine)} records of route {route_id!r}: expected one")
    record = copy.deepcopy(mine[0])
    old = len(record["infractions"]["red_light"])
    record["infractions"]["red_light"] = [f"Agent ran a red light {light} at (x={x:.1f}, y={y:.1f}), t={t:.1f} s"
                                          for t, light, x, y in lights.now]
    record["num_infractions"] = sum(len(v) for v in record["infractions"].values())
    scores = record["scores"]
    scores["score_penalty"] = _penalty(scores["score_penalty"], old, len(lights.now))
    scores["score_composed"] = max(scores["score_route"] * scores["score_penalty"], 0.0)
    evaluation = {**results_file.get("evaluation", {}), "red_lights_rescored": route_id}
    return {**results_file, **results([[record if r["route_id"] == route_id else r for r in records]]),
            "evaluation": evaluation}  # the agent, service and code kept
