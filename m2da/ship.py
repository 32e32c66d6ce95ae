"""Ship a trained run: an int8 checkpoint a quarter of the size, and its model card.

    python -m m2da.ship runs/lite_drive --da-run runs/lite_da --out checkpoints/m2da_lite.safetensors

Writes the checkpoint (weights int8 per output channel, see `m2da.checkpoint`) and, beside it,
`<name>.md`: the data, the commands, wall time, the validation figures of both runs, and what
storing int8 and running bf16 cost against the fp32 weights on validation frames (waypoints in
m, traffic and occupancy probabilities, attention CC), so the accuracy of what ships is stated
next to its size.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path

import numpy as np
import torch

from . import checkpoint, saliency
from .dataset import ShardDataset
from .model import for_inference
from .training import split_shards

CARD_FRAMES = 32  # validation frames the int8 / bf16 comparison runs on


def compare(reference: torch.nn.Module, other: torch.nn.Module, batches: list[tuple[dict, dict]]) -> dict:
    """Largest differences of `other` from `reference` over the batches."""
    worst = {"waypoints_m": 0.0, "traffic_prob": 0.0, "occupancy_prob": 0.0}
    cc = []
    with torch.no_grad():
        for inputs, _ in batches:
            a, b = reference(inputs), other(inputs)
            worst["waypoints_m"] = max(worst["waypoints_m"], float((a["waypoints"] - b["waypoints"]).abs().max()))
            worst["traffic_prob"] = max(worst["traffic_prob"],
                                        float((a["traffic"].sigmoid() - b["traffic"].sigmoid()).abs().max()))
            worst["occupancy_prob"] = max(worst["occupancy_prob"], float(
                (a["objects"][..., 0].sigmoid() - b["objects"][..., 0].sigmoid()).abs().max()))
            if a.get("attention") is not None:
                cc += [saliency.cc(p, q) for p, q in zip(a["attention"].exp()[:, 0].numpy(),
                                                         b["attention"].exp()[:, 0].numpy())]
    if cc:
        worst["attention_cc_min"] = float(np.min(cc))
    return worst


def validation_batches(meta: dict, cfg, frames: int) -> list[tuple[dict, dict]]:
    train_cfg = json.loads(meta["train_config"])
    _, held, _ = split_shards(tuple(Path(p) for p in train_cfg["data"]), tuple(json.loads(meta["val_towns"])))
    data = ShardDataset(held, cfg)
    picks = np.linspace(0, len(data) - 1, min(frames, len(data))).astype(int)
    batches = []
    for start in range(0, len(picks), 8):
        items = [data[int(i)] for i in picks[start:start + 8]]
        batches.append(tuple({k: torch.stack([it[j][k] for it in items]) for k in items[0][j]} for j in (0, 1)))
    return batches


def run_summary(path: Path) -> dict:
    """A training run folder: its checkpoint metadata and history."""
    meta = checkpoint.read_metadata(path / "last.safetensors")
    history = json.loads((path / "history.json").read_text())
    return {"meta": meta, "history": history, "config": json.loads(meta.get("train_config", "{}"))}


def command_of(cfg: dict) -> str:
    args = [f"m2da-train {cfg['kind']}", "--data " + " ".join(cfg["data"]), f"--out {cfg['out']}",
            f"--preset {cfg['preset']}", f"--epochs {cfg['epochs']}", f"--batch-size {cfg['batch_size']}"]
    if cfg.get("lr"):
        args.append(f"--lr {cfg['lr']}")
    if cfg.get("da"):
        args.append(f"--da {cfg['da']}")
    if cfg.get("variant", "m2da") != "m2da":
        args.append(f"--variant {cfg['variant']}")
    if cfg.get("precision", "fp32") != "fp32":
        args.append(f"--precision {cfg['precision']}")
    if cfg.get("max_steps"):
        args.append(f"--max-steps {cfg['max_steps']}")
    return " ".join(args)


def history_table(history: list[dict], keys: list[str]) -> list[str]:
    keys = [k for k in keys if any(k in row for row in history)]
    lines = ["| epoch | " + " | ".join(keys) + " | seconds |", "|---|" + "---|" * (len(keys) + 1)]
    for row in history:
        cells = [f"{row[k]:.4g}" if isinstance(row.get(k), float) else str(row.get(k, "-")) for k in keys]
        lines.append(f"| {row['epoch']} | " + " | ".join(cells) + f" | {row['seconds']:.0f} |")
    return lines


DRIVE_KEYS = ["train_total", "val_total", "train_waypoints", "val_waypoints", "val_object_probability",
              "val_red_light", "val_junction", "skipped_batches"]
DA_KEYS = ["train_total", "val_KLD", "val_CC", "val_SIM", "val_NSS", "skipped_batches"]


def model_card(out: Path, drive: dict, da: dict | None, errors: dict, size_mb: float, data_summaries: list) -> str:
    cfg = drive["config"]
    lines = [f"# Model card: `{out.name}`", "",
             f"M2DA `{cfg['preset']}` trained here by imitation of the simulator's privileged expert "
             f"(`m2da-sim collect`). {size_mb:.1f} MB, weights stored int8 per output channel "
             f"(`m2da.checkpoint`), dequantized to fp32 at load; the service runs them in bf16 where the "
             f"CPU has native bf16 (AVX512-BF16 / AMX) or on a GPU, else in fp32.", "",
             "## Data", ""]
    for summary in data_summaries:
        lines.append(f"- `{summary['folder']}`: {summary['frames']} frames in towns {summary['towns']}, "
                     f"{summary['shards']} episodes")
    lines += [f"- training frames {drive['meta']['frames']}, validation towns {drive['meta']['val_towns']} "
              "(held out; never the `long10` / `longest36` / `smoke` towns)",
              "- attention target: the simulator's synthetic prior (route look-ahead, lights and signs, agents "
              "by risk), **not human gaze**", "", "## Training", ""]
    runs = [("DA predictor", da, DA_KEYS)] if da else []
    for title, run, keys in [*runs, ("driving model", drive, DRIVE_KEYS)]:
        wall = sum(r["seconds"] for r in run["history"])
        lines += [f"### {title}", "", f"`{command_of(run['config'])}`", "",
                  f"Wall time {wall / 60:.1f} min on this machine.", "", *history_table(run["history"], keys), ""]
    lines += ["## What int8 storage and bf16 inference cost", "",
              f"Largest differences over {CARD_FRAMES} validation frames, against the fp32 weights run in fp32:", "",
              "| run as | waypoints (m) | traffic prob. | occupancy prob. | attention CC (min) |",
              "|---|---|---|---|---|"]
    for name, e in errors.items():
        lines.append(f"| {name} | {e['waypoints_m']:.4f} | {e['traffic_prob']:.4f} | {e['occupancy_prob']:.4f} | "
                     f"{e.get('attention_cc_min', float('nan')):.4f} |")
    lines += ["", "## Limits", "",
              "- Trained on a small dataset on a 2-core CPU: it is far from converged. Closed-loop scores are in the "
              "README's evaluation table.",
              "- The simulator's images are stylised (flat-shaded bodies, no textures); nothing here transfers to "
              "real cameras without retraining."]
    return "\n".join(lines) + "\n"


def ship(drive_run: Path, out: Path, da_run: Path | None = None) -> tuple[Path, Path]:
    drive = run_summary(drive_run)
    da = run_summary(da_run) if da_run else None
    model, cfg = checkpoint.load(drive_run / "last.safetensors")
    meta = {k: drive["meta"][k] for k in ("kind", "epoch", "preset", "data", "frames", "val_towns", "validation",
                                          "train_config", "wall_s") if k in drive["meta"]}
    meta.update(trained="true", source_digest=checkpoint.digest(drive_run / "last.safetensors"))
    if da:
        meta["da_validation"] = da["meta"]["validation"]
    checkpoint.save(out, model, meta, weights="int8")
    shipped, _ = checkpoint.load(out)
    model.eval(), shipped.eval()
    batches = validation_batches(drive["meta"], cfg, CARD_FRAMES)
    bf16 = for_inference(copy.deepcopy(shipped), "bf16")
    errors = {"int8 weights, fp32": compare(model, shipped, batches),
              "int8 weights, bf16 (the service)": compare(model, bf16, batches)}
    summaries = []
    for folder in json.loads(drive["meta"]["data"]):
        s = json.loads((Path(folder) / "summary.json").read_text()) if (Path(folder) / "summary.json").exists() \
            else {}
        summaries.append({"folder": folder, "frames": s.get("frames", "?"), "shards": s.get("shards", "?"),
                          "towns": ", ".join(sorted(s.get("frames_by_town", {}))) or "?"})
    card = out.with_suffix(".md")
    card.write_text(model_card(out, drive, da, errors, out.stat().st_size / 1e6, summaries))
    return out, card


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m m2da.ship", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("drive_run", type=Path, help="an m2da-train drive --out folder")
    parser.add_argument("--da-run", type=Path, help="the m2da-train attention --out folder its DA came from")
    parser.add_argument("--out", type=Path, default=Path("checkpoints/m2da_lite.safetensors"))
    args = parser.parse_args(argv)
    try:
        path, card = ship(args.drive_run, args.out, args.da_run)
    except (ValueError, OSError, KeyError, checkpoint.CheckpointError) as exc:
        print(f"m2da.ship: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB) and {card}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
