"""Expert driving data for training: `m2da-sim collect --towns 101 102 --frames 20000 --out DIR`.

Episodes are random routes (200-600 m) in training towns only, each with its own weather,
daylight, traffic density and scenarios. The expert drives at 20 Hz; every 10th step (2 Hz)
becomes a frame with every model input and label (see `m2da.data` for the shard layout).
Now and then the expert's steering is pushed off for 0.5-1 s, so the data shows recoveries;
frames during a push, and frames whose 5 s waypoint label would include one, are left out.
One shard per episode, written atomically, and a manifest: a stopped run resumes where it
stopped (only the episode in progress is lost); the manifest keeps the settings, and a
resume with other ones is refused. A summary (frames, towns, label statistics) is written at
the end. `m2da-sim relabel DIR` recomputes the traffic labels of a folder by replaying its
drives without sensors (`relabel`).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from m2da.data import COMMANDS, DataError, read_shard, replace_field, summarize, write_shard

from .attention_target import attention_target
from .expert import Expert
from .make_suites import LONG10_TOWN, LONGEST36_TOWNS, SMOKE_TOWN, TRAINING_TOWNS
from .route import random_route
from .run import make_episode
from .scoring import RouteScorer
from .sensors import Sensors, future_waypoints, truth
from .town import LIGHT_PHASES, STOP_LINE_SETBACK, Town, TownParams
from .weather import DAYLIGHTS, WEATHERS
from .world import SCENARIOS

EVALUATION_TOWNS = (LONG10_TOWN, *LONGEST36_TOWNS, SMOKE_TOWN)
LIGHT_LABEL_M = 10.0  # a light that says stop is a red light label from this far before its line
LABEL_STEPS = 100  # 10 waypoints x 0.5 s at 20 Hz
MAX_EMPTY_EPISODES = 5
DENSITY_CHOICES = ("empty", "light", "normal", "normal", "dense")


@dataclass
class CollectConfig:
    """towns: town seeds (training towns only); frames: how many to collect in all; every:
    simulation steps between frames (10 = 2 Hz); max_episode_s: an episode's longest drive;
    perturb_*: the pushes (seconds between, seconds long, steering offset); late_stop_share:
    the share of lights the expert stands for late_stop_m m (uniform) past the line instead of
    at it, in the crosswalk (labelled red light, as the light still says stop there);
    green_wait_share: the share of lights at which the expert, having stood for it, stands
    green_wait_s s (uniform) more once it turns green (labelled no red light)."""

    out: Path
    towns: tuple[int, ...] = TRAINING_TOWNS
    frames: int = 1000
    seed: int = 0
    every: int = 10
    max_episode_s: float = 150.0
    perturb_every_s: tuple[float, float] = (6.0, 12.0)
    perturb_length_s: tuple[float, float] = (0.5, 1.0)
    perturb_steer: tuple[float, float] = (0.2, 0.5)
    late_stop_share: float = 0.0
    late_stop_m: tuple[float, float] = (1.0, 3.5)
    green_wait_share: float = 0.0
    green_wait_s: tuple[float, float] = (1.0, 4.0)

    def __post_init__(self):
        bad = [t for t in self.towns if t in EVALUATION_TOWNS]
        if bad:
            raise ValueError(f"towns {bad} are evaluation towns (long10 {LONG10_TOWN}, longest36 {LONGEST36_TOWNS}, "
                             f"smoke {SMOKE_TOWN}); collect in training towns such as {TRAINING_TOWNS}")
        if not self.towns or self.frames < 1 or self.every < 1:
            raise ValueError(f"towns={self.towns}, frames={self.frames}, every={self.every}: expected at least one "
                             "town, frames >= 1, every >= 1")
        low, high = self.late_stop_m
        if not (0 <= self.late_stop_share <= 1 and 0 <= low <= high < STOP_LINE_SETBACK):
            raise ValueError(f"late_stop_share={self.late_stop_share}, late_stop_m={self.late_stop_m}: expected a "
                             f"share in [0, 1] and 0 <= low <= high < {STOP_LINE_SETBACK} m (the crosswalk's length)")
        low, high = self.green_wait_s
        green = dict(LIGHT_PHASES)["green"]
        if not (0 <= self.green_wait_share <= 1 and 0 <= low <= high < green):
            raise ValueError(f"green_wait_share={self.green_wait_share}, green_wait_s={self.green_wait_s}: expected a "
                             f"share in [0, 1] and 0 <= low <= high < {green} s (a green phase)")


def episode_spec(town_seed: int, index: int, rng: np.random.Generator) -> dict:
    params = TownParams()
    route = random_route(Town.generate(town_seed, params), rng, 200.0, 600.0, f"train_{town_seed}_{index}")
    scenarios = [s for s in SCENARIOS if rng.random() < 0.3]
    return {"route_id": route.route_id, "town": {"seed": town_seed, "params": dataclasses.asdict(params)},
            "lanes": route.lane_ids, "weather": str(rng.choice(WEATHERS)), "daylight": str(rng.choice(DAYLIGHTS)),
            "density": str(rng.choice(DENSITY_CHOICES)), "scenarios": scenarios, "seed": int(rng.integers(1 << 30))}


def drive_episode(spec: dict, cfg: CollectConfig, rng: np.random.Generator, sample=None) -> list[dict]:
    """The frames of one expert drive, labelled. `sample(world, expert, sensors)` makes a frame's
    dict (default frame_sample: every input and label); the drive does not depend on it."""
    sample = sample or frame_sample
    world = make_episode(spec).world
    expert = Expert(world, per_light(cfg.late_stop_share, cfg.late_stop_m, [spec["seed"], 1]),
                    per_light(cfg.green_wait_share, cfg.green_wait_s, [spec["seed"], 2]))
    sensors = Sensors(world)
    scorer = RouteScorer(world.route.points, spec["route_id"])
    poses, pending, pushes = [], [], []  # pushes: (first step, last step)
    next_push = rng.uniform(*cfg.perturb_every_s)
    push_until, push = -1.0, 0.0
    for step in range(int(cfg.max_episode_s / 0.05)):
        t = world.time
        control = expert.act()
        if t >= next_push:
            length = rng.uniform(*cfg.perturb_length_s)
            push_until, push = t + length, rng.choice([-1, 1]) * rng.uniform(*cfg.perturb_steer)
            pushes.append((step, step + int(length / 0.05)))
            next_push = push_until + rng.uniform(*cfg.perturb_every_s)
        pushing = t < push_until
        if step % cfg.every == 0 and not pushing:
            pending.append((step, sample(world, expert, sensors)))
        poses.append((world.ego.x, world.ego.y, world.ego.yaw))
        steer = float(np.clip(control.steer + (push if pushing else 0.0), -1, 1))
        if scorer.step(world.step(steer, control.throttle, control.brake)):
            break
    poses = np.array(poses)
    frames = []
    for step, sample in pending:
        if step + LABEL_STEPS >= len(poses) or any(step < start <= step + LABEL_STEPS for start, _ in pushes):
            continue
        sample["waypoints"] = future_waypoints(poses, step)
        frames.append(sample)
    return frames


def per_light(share: float, span: tuple[float, float], seed) -> Callable[[int, int], float]:
    """f(junction, road) for the Expert: for `share` of the lights, drawn once per light from
    a generator of its own `seed` (the pushes' draws stay as they were), a value uniform in
    `span` (metres past the line, seconds of green waited); 0 for the rest."""
    rng, drawn = np.random.default_rng(seed), {}

    def draw(junction: int, road: int) -> float:
        if (junction, road) not in drawn:
            chosen = rng.random() < share
            drawn[junction, road] = float(rng.uniform(*span)) if chosen else 0.0
        return drawn[junction, road]
    return draw


def frame_sample(world, expert: Expert, sensors: Sensors) -> dict:
    frame = sensors.read()
    labels = truth(world)
    half = {name: cv2.resize(img, (400, 300), interpolation=cv2.INTER_AREA) for name, img in frame.images.items()}
    return {**half, "lidar": frame.lidar, "stamp": frame.stamp, "speed": frame.speed,
            "target_point": frame.target_point, "command": COMMANDS.index(frame.command),
            "pose": pose_of(world), "object_map": labels["object_map"], "traffic": traffic_label(world, expert),
            "attention": (attention_target(world, sensors.index) * 255).round().astype(np.uint8)}


def traffic_label(world, expert: Expert) -> np.ndarray:
    """(3,) uint8: a red or yellow light says stop; the expert is stopping at a stop sign; the
    ego is in a junction.

    The red light label is on while the expert is stopping for the light (Expert.stopping_for)
    or the light says stop with its line at most LIGHT_LABEL_M ahead (Expert.light_says_stop).
    The stopping part alone starts where braking does, which depends on the ego's speed (8.6 m
    from 4 m/s, 1.6 m standing), but the model reads the red light from the front camera's
    signal band alone (`heads.signal_only`), which shows the light, not the speed: one picture
    was labelled both ways, and the head learnt to fire only at the line. The stop sign label
    keeps the expert's stop: its hold at the line is what the controller copies."""
    why = expert.stopping_for()
    light = why in ("red_light", "yellow_light") or expert.light_says_stop(LIGHT_LABEL_M)
    return np.array([light, why == "stop_sign", world.town.in_junction(world.ego.position) is not None], np.uint8)


def pose_of(world) -> np.ndarray:
    """(3,) world x, y (m), yaw (rad) of the ego."""
    return np.array([world.ego.x, world.ego.y, world.ego.yaw])


def relabel(folder: Path, seed: int | None = None, progress: bool = True) -> dict:
    """Recompute the traffic labels of a collected folder in place, by replaying each episode
    without sensors (the drive is deterministic given the collect config); the new summary.
    Each replay must reproduce its shard's poses, or the simulator has changed since the
    collection and the folder must be collected again. `seed`: the collect run's --seed, for
    folders whose manifest predates the stored config."""
    folder = Path(folder)
    manifest = _read_manifest(folder)
    cfg = _config_of(folder, manifest, seed)
    shards = [(i, e) for i, e in enumerate(manifest["episodes"]) if e["shard"]]
    for index, episode in tqdm(shards, desc="relabel", unit="episode", disable=not progress):
        path = folder / episode["shard"]
        shard = read_shard(path)
        rng = np.random.default_rng([cfg.seed, index])
        spec = episode_spec(episode["town"], index, rng)
        if spec["seed"] != shard["meta"].get("seed"):
            raise DataError(f"shard {str(path)!r}: its episode seed {shard['meta'].get('seed')} is not the one collect "
                            f"seed {cfg.seed} gives ({spec['seed']}); pass the collect run's --seed")
        frames = drive_episode(spec, cfg, rng, lambda w, x, _: {"pose": pose_of(w), "traffic": traffic_label(w, x)})
        poses = np.array([f["pose"] for f in frames], np.float32)
        if poses.shape != shard["pose"].shape or not np.allclose(poses, shard["pose"], atol=1e-3):
            raise DataError(f"shard {str(path)!r}: the replay gives {len(frames)} frames where the shard has "
                            f"{len(shard['pose'])}, or other poses; the simulator has changed since this folder "
                            "was collected, so collect it again")
        replace_field(path, "traffic", np.array([f["traffic"] for f in frames]))
    summary = summarize([folder / e["shard"] for _, e in shards])
    _write_json(folder / "summary.json", summary)
    return summary


def _read_manifest(folder: Path) -> dict:
    path = folder / "manifest.json"
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(f"{str(folder)!r} has no manifest.json: not a collect folder") from None
    except json.JSONDecodeError as exc:
        raise DataError(f"{str(path)!r} is not valid JSON ({exc})") from None
    if not isinstance(manifest.get("episodes"), list):
        raise DataError(f"{str(path)!r} has no list of episodes")
    return manifest


def _config_of(folder: Path, manifest: dict, seed: int | None) -> CollectConfig:
    """The collect config a folder was made with: from its manifest, or the defaults with `seed`."""
    stored = manifest.get("config")
    if stored is None:
        if seed is None:
            raise DataError(f"{str(folder)!r}: its manifest does not record the collect seed; pass the seed "
                            "the folder was collected with")
        towns = tuple(sorted({e["town"] for e in manifest["episodes"]}))
        return CollectConfig(folder, towns=towns, seed=seed)
    if seed is not None and seed != stored["seed"]:
        raise DataError(f"{str(folder)!r} was collected with seed {stored['seed']}, not {seed}")
    pairs = ("perturb_every_s", "perturb_length_s", "perturb_steer", "late_stop_m", "green_wait_s")
    return CollectConfig(folder, **{**stored, "towns": tuple(stored["towns"]),
                                    **{k: tuple(stored[k]) for k in pairs if k in stored}})


def _replay_fields(cfg: CollectConfig) -> dict:
    """The config fields a folder's drives depend on (stored in its manifest)."""
    return {k: v for k, v in dataclasses.asdict(cfg).items() if k not in ("out", "frames")}


def collect(cfg: CollectConfig, progress: bool = True) -> dict:
    """Collect until cfg.frames frames are on disk (resuming a run in cfg.out); the summary."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / "manifest.json"
    manifest = _read_manifest(out) if manifest_path.exists() else {"episodes": []}
    fields = json.loads(json.dumps(_replay_fields(cfg)))  # tuples as lists, as JSON keeps them
    stored = manifest.setdefault("config", fields)
    defaults = json.loads(json.dumps(_replay_fields(CollectConfig(out))))  # for settings newer than the folder
    diff = {k: (stored.get(k), v) for k, v in fields.items() if stored.get(k, defaults[k]) != v}
    if diff:
        raise ValueError(f"{str(out)!r} was collected with other settings (stored, now): {diff}; resume with the "
                         "same ones or collect into a new folder")
    done = sum(e["frames"] for e in manifest["episodes"])
    bar = tqdm(total=cfg.frames, initial=min(done, cfg.frames), desc="frames", unit="frame", disable=not progress)
    index = len(manifest["episodes"])
    empty = 0
    while done < cfg.frames:
        if empty >= MAX_EMPTY_EPISODES:
            raise RuntimeError(f"{empty} episodes in a row gave no frames: episodes of {cfg.max_episode_s} s leave "
                               f"no frame with a {LABEL_STEPS * 0.05:g} s label clear of the pushes every "
                               f"{cfg.perturb_every_s} s; lengthen the episodes or space the pushes")
        town = cfg.towns[index % len(cfg.towns)]
        rng = np.random.default_rng([cfg.seed, index])
        spec = episode_spec(town, index, rng)
        frames = drive_episode(spec, cfg, rng)
        if frames:
            shard = f"shard_{index:05d}.npz"
            write_shard(out / shard, frames, {"town": town, "route_id": spec["route_id"], "weather": spec["weather"],
                                              "daylight": spec["daylight"], "density": spec["density"],
                                              "scenarios": spec["scenarios"], "seed": spec["seed"]})
            manifest["episodes"].append({"shard": shard, "town": town, "frames": len(frames)})
        else:
            manifest["episodes"].append({"shard": None, "town": town, "frames": 0})
        _write_json(manifest_path, manifest)
        done += len(frames)
        empty = 0 if frames else empty + 1
        bar.update(min(len(frames), max(cfg.frames - bar.n, 0)))
        index += 1
    bar.close()
    summary = summarize([out / e["shard"] for e in manifest["episodes"] if e["shard"]])
    _write_json(out / "summary.json", summary)
    return summary


def _write_json(path: Path, value) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(value, indent=1))
    os.replace(tmp, path)


