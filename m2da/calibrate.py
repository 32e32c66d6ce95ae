"""`m2da-calibrate`: choose a shipped checkpoint's stop levels again, on fresh held-out frames.

    m2da-sim collect --towns 108 --frames 1600 --seed 4545 --out data/val108
    m2da-calibrate checkpoints/m2da_lite.safetensors --data data/val108 [--json levels.json] [--png peaks.png]

`m2da.ship` chooses the red light and stop sign thresholds, the stop sign's confirm level and
the object map's threshold on its run's validation frames (`m2da.ship.calibrate`), and stores
them in the checkpoint's controller config. This runs the same choice for a checkpoint on
other frames of its held-out towns (the checkpoint's `val_towns`; frames of a town it trained
on would flatter its heads), for a level added after its shipping day or to check one, and
prints each beside the value the checkpoint stores. It changes nothing: `m2da-retune --set`
stores a level (the line it prints), under a new digest. Beside them, the stored levels'
figures on the frames of each weather and of each daylight (`by_look`): whether a head that
falls short does so in fog or at night.
"""

from __future__ import annotations

import argparse
import json
import sys
import zipfile
from pathlib import Path

import numpy as np

from . import checkpoint
from .ship import CALIBRATION_PER_EPISODE, calibrate, calibrate_confirm, detection_scores

LOOKS = ("weather", "daylight")  # the shard meta's keys `by_look` splits the frames by


def readable(shard: Path) -> Path:
    """The shard, once its archive opens: a clear error now, not a traceback mid-pass."""
    try:
        np.load(shard).close()
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{shard}: not a readable shard ({exc})") from exc
    return shard


def held_out_shards(folders: list[Path], towns: set[int]) -> list[Path]:
    """The shards of these collect folders, each of whose towns must be among `towns`."""
    shards = []
    for folder in folders:
        manifest = folder / "manifest.json"
        if not manifest.exists():
            raise ValueError(f"data folder {str(folder)!r} has no manifest.json (make it with m2da-sim collect)")
        for episode in json.loads(manifest.read_text())["episodes"]:
            if not episode["shard"]:
                continue
            if episode["town"] not in towns:
                raise ValueError(f"{folder / episode['shard']} is from town {episode['town']}, which the checkpoint "
                                 f"did not hold out (its val_towns: {sorted(towns)}): calibrate on held-out towns")
            shards.append(readable(folder / episode["shard"]))
    if not shards:
        raise ValueError(f"data folders {[str(f) for f in folders]} hold no frames")
    return shards


def shard_looks(shards: list[Path]) -> list[dict[str, str]]:
    """Each shard's weather and daylight (LOOKS), from its meta."""
    looks = []
    for path in shards:
        with np.load(path) as z:
            meta = json.loads(str(z["meta"]))
        looks.append({key: str(meta.get(key)) for key in LOOKS})
    return looks


def by_look(outputs: dict[str, np.ndarray], looks: list[dict[str, str]], cfg) -> dict[str, dict[str, dict]]:
    """The stored stop levels' figures (`cfg.controller`) on the frames of each weather and of
    each daylight: `outputs` of `m2da.ship.calibrate`, whose 'episode' indexes `looks` (one per
    shard). -> {'weather': {name: figures}, 'daylight': {...}}, each with the episodes and
    frames, the red light's positive frames, precision and recall (None with no firing or no
    positive), and the stop sign's approaches, the lowest of their peaks and the share reaching
    the stored confirm level, and its glimpses and the share reaching it (`calibrate_confirm`)."""
    c = cfg.controller
    traffic, label, episode, speed = outputs["traffic"], outputs["traffic_label"], outputs["episode"], outputs["speed"]
    out: dict[str, dict[str, dict]] = {}
    for key in LOOKS:
        out[key] = {}
        for name in sorted({look[key] for look in looks}):
            shards = [i for i, look in enumerate(looks) if look[key] == name]
            of = np.isin(episode, shards)
            red = detection_scores(traffic[of, 0], label[of, 0], c.red_light_threshold)
            fired, positives = int((traffic[of, 0] >= c.red_light_threshold).sum()), int(label[of, 0].sum())
            sign = calibrate_confirm(traffic[of, 1], label[of, 1], episode[of], speed[of], c.stop_sign_threshold,
                                     c.stop_sign_confirm)
            out[key][name] = {
                "episodes": len(shards), "frames": int(of.sum()), "red_light_positives": positives,
                "red_light_precision": red["precision"] if fired else None,
                "red_light_recall": red["recall"] if positives else None,
                "sign_approaches": sign["approaches"], "lowest_approach": min(sign["approach_peaks"], default=None),
                "approaches_reaching": sign["config"]["approaches_reaching"], "glimpses": sign["firings"],
                "glimpses_reaching": sign["config"]["firings_reaching"]}
    return out


def look_line(name: str, figures: dict) -> str:
    """One line of `by_look`'s figures for a weather or daylight."""
    def num(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f}"

    return (f"  {name:12s} {figures['episodes']:3d} ep {figures['frames']:5d} frames  red light "
            f"{num(figures['red_light_precision'])}/{num(figures['red_light_recall'])} of "
            f"{figures['red_light_positives']}  signs {figures['sign_approaches']} (lowest "
            f"{num(figures['lowest_approach'])}, {num(figures['approaches_reaching'])} reach)  glimpses "
            f"{figures['glimpses']} ({num(figures['glimpses_reaching'])} reach)")


def levels(path: Path, folders: list[Path]) -> dict:
    """The levels chosen on the frames of `folders` beside those the checkpoint stores:
    {'frames', 'episodes', 'digest', 'levels': {setting: {'stored', 'chosen', 'learnt', ...}}}."""
    meta = checkpoint.read_metadata(path)
    if "val_towns" not in meta:
        raise ValueError(f"{path} records no held-out towns (val_towns): it was not trained by m2da-train")
    shards = held_out_shards(folders, set(json.loads(meta["val_towns"])))
    model, cfg = checkpoint.load(path)
    model.eval()
    outputs, stops, confirm, objects = calibrate(model, shards, cfg.controller.stop_sign_confirm)
    found = {f"controller.{name}_threshold": {"stored": getattr(cfg.controller, f"{name}_threshold"),
                                               "chosen": c["chosen"]["threshold"], "learnt": c["learnt"],
                                               "positives": c["positives"], "precision": c["chosen"]["precision"],
                                               "recall": c["chosen"]["recall"]} for name, c in stops.items()}
    found["controller.stop_sign_confirm"] = {
        "stored": cfg.controller.stop_sign_confirm, "chosen": confirm["chosen"]["confirm"], "learnt": confirm["learnt"],
        "approaches": confirm["approaches"], "missed": confirm["missed"], "standing": confirm["standing"],
        "approaches_reaching": confirm["chosen"]["approaches_reaching"],
        "firings": confirm["firings"], "firings_reaching": confirm["chosen"]["firings_reaching"],
        "approach_peaks": confirm["approach_peaks"], "firing_peaks": confirm["firing_peaks"],
        "stored_reached_by": {"approaches": confirm["config"]["approaches_reaching"],
                              "glimpses": confirm["config"]["firings_reaching"]}}
    found["objects.threshold"] = {"stored": cfg.objects.threshold, "chosen": objects["chosen"]["threshold"],
                                  "learnt": objects["learnt"], "precision": objects["chosen"]["precision"],
                                  "recall": objects["chosen"]["recall"]}
    return {"frames": len(outputs["traffic"]), "episodes": len(shards), "digest": checkpoint.digest(path)[:12],
            "levels": found, "by_look": by_look(outputs, shard_looks(shards), cfg)}


def share(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def describe(level: dict) -> str:
    """One line of figures for a level of `levels`."""
    if "approaches" in level:
        stored = level["stored_reached_by"]
        return (f"{level['approaches']} sign approaches, {share(level['approaches_reaching'])} reach it "
                f"({share(stored['approaches'])} the stored; {level['missed']} never fired on, {level['standing']} "
                f"entered standing); {level['firings']} glimpses, {share(level['firings_reaching'])} reach it "
                f"({share(stored['glimpses'])} the stored)")
    count = f"{level['positives']} positive frames, " if "positives" in level else ""
    return f"{count}precision {level['precision']:.2f}, recall {level['recall']:.2f}"


def confirm_figure(level: dict, path: Path) -> Path:
    """A PNG of the stop sign's peaks: each sign approach's and each glimpse's (dots), and the
    stored and chosen confirm levels (lines)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    rng = np.random.default_rng(0)  # jitter, so equal peaks stay apart
    for x, (name, peaks) in enumerate((("sign approaches", level["approach_peaks"]),
                                       ("glimpses (no sign)", level["firing_peaks"]))):
        ax.scatter(x + rng.uniform(-0.15, 0.15, len(peaks)), peaks, s=18, label=f"{name}: {len(peaks)}")
    for value, name, style in ((level["stored"], "stored", "--"), (level["chosen"], "chosen", ":")):
        ax.axhline(value, color="k", linestyle=style, linewidth=1, label=f"{name} confirm {value:.2f}")
    ax.set(xticks=[0, 1], xticklabels=["sign approaches", "glimpses"], ylim=(0, 1.02), xlim=(-0.5, 1.5),
           ylabel="stop sign output, highest of the run", title="The stop sign's confirm level")
    ax.legend(loc="lower center", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="m2da-calibrate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--data", type=Path, nargs="+", required=True, help="collect folders of held-out towns")
    parser.add_argument("--json", type=Path, help="also write the levels and their figures here")
    parser.add_argument("--png", type=Path, help="also draw the stop sign's approach and glimpse peaks here")
    args = parser.parse_args(argv)
    try:
        found = levels(args.checkpoint, args.data)
    except (ValueError, OSError, KeyError, checkpoint.CheckpointError) as exc:
        print(f"m2da-calibrate: {exc}", file=sys.stderr)
        return 2
    print(f"{args.checkpoint} ({found['digest']}): {found['frames']} frames of {found['episodes']} held-out episodes "
          f"(at most {CALIBRATION_PER_EPISODE} of each)")
    print(f"{'setting':32s} {'stored':>7s} {'chosen':>7s}  figures at the chosen level")
    changed = []
    for setting, level in found["levels"].items():
        note = "" if level["learnt"] else " (none qualifies: the stored one stays)"
        print(f"{setting:32s} {level['stored']:7.2f} {level['chosen']:7.2f}  {describe(level)}{note}")
        if level["learnt"] and abs(level["chosen"] - level["stored"]) > 1e-9 and setting.startswith("controller."):
            changed.append(f"{setting}={level['chosen']:g}")
    if changed:
        print(f"to store: m2da-retune {args.checkpoint} --set {' '.join(changed)} --out {args.checkpoint}")
    stored = {k.split(".")[1]: f"{v['stored']:g}" for k, v in found["levels"].items() if k.startswith("controller.")}
    print(f"at the stored levels ({', '.join(f'{k} {v}' for k, v in stored.items())}): red light precision/recall, "
          "and the sign approaches and glimpses that reach the confirm level, by")
    for key, names in found["by_look"].items():
        print(f"{key}:")
        for name, figures in names.items():
            print(look_line(name, figures))
    if args.json:
        args.json.write_text(json.dumps(found, indent=1) + "\n")
    if args.png:
        print(f"{confirm_figure(found['levels']['controller.stop_sign_confirm'], args.png)}: the confirm level's peaks")
    return 0


if __name__ == "__main__":
    sys.exit(main())
