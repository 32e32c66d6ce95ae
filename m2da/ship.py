"""Ship a trained run: an int8 checkpoint a quarter of the size, and its model card.

    python -m m2da.ship runs/lite_drive --da-run runs/lite_da --out checkpoints/m2da_lite.safetensors

Writes the checkpoint (weights int8 per output channel, see `m2da.checkpoint`) and, beside it,
`<name>.md`: the data, the commands, wall time, the validation figures of both runs (and of
the runs its --init weights came from), whether the model's outputs depend on its inputs at
all (`m2da.probe`), the red light / stop sign thresholds and the stop sign's confirm level
chosen on validation frames (written into the shipped controller config, today's
`ControllerConfig` otherwise: it is not trained, and the run's copy is the one of its
training day), what the red light output reads while the
car stands at red, at green after a red stand and elsewhere, the object map's detection
threshold chosen the same way and how well it then finds the labelled agents (an object map
that finds none leaves the tracker the LiDAR's clusters, `config.LIDAR_TRACKING`), and what
storing int8 and running bf16 cost against the fp32 weights on validation frames (waypoints
in m, traffic and occupancy probabilities, attention CC), so the accuracy of what ships is
stated next to its size.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from . import checkpoint, saliency
from .ablations import variant
from .config import LIDAR_TRACKING, ControllerConfig, M2DAConfig, preset
from .controller import STANDING
from .model import for_inference
from .objects import decode
from .probe import COLLAPSED, collapsed, episode_batches, input_sensitivity, spread
from .training import split_shards

CARD_FRAMES = 32  # validation frames the int8 / bf16 comparison runs on
CALIBRATION_PER_EPISODE = 1000  # at most this many frames of each validation episode choose the thresholds: 40
# left 200 frames with 34 red lights in session 15, too few to tell 0.3 from 0.5 (F1 0.87 and 0.86 on all 463)
THRESHOLDS = np.round(np.arange(0.1, 0.91, 0.05), 2)  # stop and detection thresholds tried
CONFIRM_RECALL = 0.95  # the stop sign's confirm level is one this share of the validation's sign approaches reach
SIGN_EDGE_FRAMES = 2  # frames (1 s at 2 Hz) either side of a stop sign's labelled ones that count to its approach
MATCH_M = 2.0  # a detection within this distance of a labelled agent finds it
MIN_PRECISION = 0.5  # a calibrated threshold must be right at least as often as wrong: each false
# detection or stop brakes the car for nothing (an object map at precision 0.01 stood it on 3 of 5 routes)
TRAFFIC = ("red_light", "stop_sign", "junction")  # the traffic head's outputs, in order
SALIENCY = ("KLD", "CC", "SIM", "NSS")  # `saliency.scores`, in the card's order
STANDS = ("moving at red", "standing at red", "standing at green after a red", "standing otherwise")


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


def detection_scores(prob: np.ndarray, label: np.ndarray, threshold: float) -> dict[str, float]:
    """Precision, recall and F1 of `prob >= threshold` against boolean labels (0 where undefined)."""
    hit = prob >= threshold
    tp = float((hit & label).sum())
    precision, recall = tp / max(int(hit.sum()), 1), tp / max(int(label.sum()), 1)
    return {"threshold": float(threshold), "precision": precision, "recall": recall, "f1": f1(precision, recall)}


def f1(precision: float, recall: float) -> float:
    return 2 * precision * recall / max(precision + recall, 1e-9)


def label_frequency_bce(shards: list[Path]) -> dict[str, float]:
    """The traffic heads' BCE when always predicting the label frequency of these shards: the
    figure a head must beat to have learnt anything."""
    labels = np.concatenate([np.load(p)["traffic"] for p in shards]).astype(np.float64)
    p = labels.mean(axis=0).clip(1e-6, 1 - 1e-6)
    return {name: float(-(f * np.log(f) + (1 - f) * np.log(1 - f))) for name, f in zip(TRAFFIC, p)}


def validation_outputs(model: torch.nn.Module, batches: list[tuple[dict, dict]]) -> dict[str, np.ndarray]:
    """One pass of the model over these frames: 'traffic' (F, 3) and the object maps 'objects'
    (F, G, G, 7) with channel 0 as probabilities, beside their labels 'traffic_label' (bool)
    and 'objects_label'; with DA, 'attention' (F, 4): each frame's `saliency.scores` against
    the attention target, in SALIENCY order (else (0, 4))."""
    out = {"traffic": [], "traffic_label": [], "objects": [], "objects_label": []}
    attention = []
    with torch.no_grad():
        for inputs, targets in tqdm(batches, desc="validation episodes", unit="episode"):
            pred = model(inputs)
            maps = pred["objects"].numpy()
            maps[..., 0] = 1 / (1 + np.exp(-maps[..., 0]))
            out["traffic"].append(pred["traffic"].sigmoid().numpy())
            out["traffic_label"].append(targets["traffic"].numpy() > 0.5)
            out["objects"].append(maps)
            out["objects_label"].append(targets["objects"].numpy())
            if "attention" in pred and "attention" in targets:
                attention += [[saliency.scores(p, g)[k] for k in SALIENCY] for p, g in
                              zip(pred["attention"].exp()[:, 0].numpy(), targets["attention"][:, 0].numpy())]
    return {**{k: np.concatenate(v) for k, v in out.items()}, "attention": np.array(attention).reshape(-1, 4)}


def calibrate_stops(outputs: dict[str, np.ndarray], cfg) -> dict[str, dict]:
    """For the two heads the controller stops on (red light, stop sign): the threshold in
    THRESHOLDS with the best F1 on these `validation_outputs` among those with a precision of
    at least MIN_PRECISION, and the scores at the config's threshold. A head without such a
    threshold keeps the config's ('learnt': False)."""
    probs, labels = outputs["traffic"], outputs["traffic_label"]
    out = {}
    for k, name in enumerate(TRAFFIC[:2]):
        at_config = detection_scores(probs[:, k], labels[:, k], getattr(cfg.controller, f"{name}_threshold"))
        best = best_f1([detection_scores(probs[:, k], labels[:, k], t) for t in THRESHOLDS])
        out[name] = {"chosen": best or at_config, "config": at_config, "learnt": best is not None,
                     "frames": len(labels), "positives": int(labels[:, k].sum())}
    return out


def runs(mask: np.ndarray, episode: np.ndarray) -> np.ndarray:
    """mask (F,) bool and episode (F,) int -> each frame's run number (0, 1, ...: runs of
    consecutive masked frames, one never spanning two episodes), -1 where unmasked."""
    new_episode = np.concatenate([[True], episode[1:] != episode[:-1]])
    starts = mask & (new_episode | ~np.concatenate([[False], mask[:-1]]))
    return np.where(mask, np.cumsum(starts) - 1, -1)


def run_peaks(prob: np.ndarray, run: np.ndarray) -> np.ndarray:
    """The highest `prob` of each run of `runs` (R,)."""
    return np.array([prob[run == k].max() for k in range(run.max(initial=-1) + 1)])


def share_reaching(peaks: np.ndarray, level: float) -> float | None:
    """The share of `peaks` at or over `level`; None for none."""
    return float(np.mean(peaks >= level)) if len(peaks) else None


def widen(mask: np.ndarray, episode: np.ndarray, frames: int) -> np.ndarray:
    """mask (F,) bool with each masked frame's `frames` neighbours on either side of it in the
    same episode (F,) masked too."""
    out = mask.copy()
    for shift in range(1, frames + 1):
        same = episode[shift:] == episode[:-shift]
        out[shift:] |= mask[:-shift] & same
        out[:-shift] |= mask[shift:] & same
    return out


def calibrate_confirm(prob: np.ndarray, label: np.ndarray, episode: np.ndarray, speed: np.ndarray,
                      threshold: float, default: float) -> dict:
    """The controller's `stop_sign_confirm` from validation frames: the stop sign output prob
    (F,), its label (F,) bool, each frame's episode (F,) and speed (F,, m/s). The highest value
    in THRESHOLDS, at or over `threshold`, that the output reaches on at least CONFIRM_RECALL
    of the sign approaches: a firing that falls away before reading it is taken for a glimpse
    and stops nothing. An approach is a run of frames within SIGN_EDGE_FRAMES of labelled ones
    (the label begins where the expert brakes, and the output fired a frame before or after
    it), entered moving (at its first labelled frame) and on which the output fires (reaches
    `threshold`): only there does the level decide a stop. One it never fires on is missed
    at any level ('missed'); one entered standing, queued at the line, needs no stop
    ('standing'). Beside it, the glimpses (runs at or over `threshold` outside the approaches)
    and the share of them that reach it, and the same at `default`. With no approach, or too
    few reaching `threshold`, `default` is kept ('learnt': False)."""
    near, fired = widen(label, episode, SIGN_EDGE_FRAMES), runs(prob >= threshold, episode)
    near |= np.isin(fired, fired[near & (fired >= 0)])  # with all of a firing that reaches it
    run = runs(near, episode)
    peaks = run_peaks(prob, run)
    entered = np.array([speed[np.nonzero((run == k) & label)[0][0]] >= STANDING for k in range(len(peaks))], bool)
    approaches = peaks[entered & (peaks >= threshold)]
    firings = run_peaks(prob, runs((prob >= threshold) & ~near, episode))
    usable = [float(t) for t in THRESHOLDS if t >= threshold and (share_reaching(approaches, t) or 0) >= CONFIRM_RECALL]

    def at(level: float) -> dict:
        return {"confirm": level, "approaches_reaching": share_reaching(approaches, level),
                "firings_reaching": share_reaching(firings, level)}

    def median(peaks: np.ndarray) -> float | None:
        return float(np.median(peaks)) if len(peaks) else None

    return {"chosen": at(max(usable) if usable else default), "config": at(default), "learnt": bool(usable),
            "approaches": len(approaches), "missed": int((entered & (peaks < threshold)).sum()),
            "standing": int((~entered).sum()), "firings": len(firings), "approach_peak_median": median(approaches),
            "firing_peak_median": median(firings), "approach_peaks": approaches.round(3).tolist(),
            "firing_peaks": firings.round(3).tolist()}


def calibration_frames(shards: list[Path]) -> tuple[np.ndarray, np.ndarray]:
    """Of each frame `validation_outputs` saw over `shards` (at most CALIBRATION_PER_EPISODE
    of each, as `episode_batches` takes them): its shard's index (F,) and the car's speed
    (F,, m/s)."""
    episode, speed = [], []
    for s, path in enumerate(shards):
        with np.load(path) as z:
            speed.append(z["speed"][spread(len(z["speed"]), CALIBRATION_PER_EPISODE)])
        episode.append(np.full(len(speed[-1]), s))
    return np.concatenate(episode), np.concatenate(speed)


def light_stands(speed: np.ndarray, red: np.ndarray) -> np.ndarray:
    """speed (F,) m/s and red light label (F,) bool of one episode -> each frame's name in
    STANDS, '' for a moving frame without a red light. A stand that began at a red light is
    standing at green once the label is off: the frames where a head that learnt that a car
    standing at a line sees red (session 30) is wrong."""
    kinds, began_red = [], False
    for i, (v, r) in enumerate(zip(speed, red)):
        standing = v < STANDING
        if standing and (i == 0 or speed[i - 1] >= STANDING):
            began_red = bool(r)
        kinds.append(STANDS[1 if r else 2 if began_red else 3] if standing else STANDS[0] if r else "")
    return np.array(kinds)


def red_light_by_stand(outputs: dict[str, np.ndarray], threshold: float) -> dict[str, dict]:
    """The red light output of `calibrate`'s outputs by `light_stands` of each episode's
    frames: frames, median and the share at or over threshold."""
    red, label, episode, speed = outputs["traffic"][:, 0], outputs["traffic_label"][:, 0], outputs["episode"], \
        outputs["speed"]
    if len(episode) != len(red):
        raise ValueError(f"{len(red)} red light outputs for {len(episode)} calibration frames")
    kinds = np.concatenate([light_stands(speed[episode == e], label[episode == e]) for e in np.unique(episode)]) \
        if len(red) else np.array([], str)
    out = {}
    for kind in STANDS:
        of = red[kinds == kind]
        out[kind] = {"frames": len(of), "median": float(np.median(of)) if len(of) else None,
                     "over": float((of >= threshold).mean()) if len(of) else None}
    return out


def best_f1(scores: list[dict]) -> dict | None:
    """The scores (dicts with 'precision' and 'f1') with the best F1 among those with a
    precision of at least MIN_PRECISION and some true positive, or None."""
    usable = [r for r in scores if r["precision"] >= MIN_PRECISION and r["f1"] > 0]
    return max(usable, key=lambda r: r["f1"]) if usable else None


def calibrate_objects(outputs: dict[str, np.ndarray], cfg) -> dict:
    """The detection threshold in THRESHOLDS with the best F1 of `detection_match` on
    these `validation_outputs` among those with a precision of at least MIN_PRECISION, and the
    scores at the config's threshold; without such a threshold the config's stays ('learnt':
    False)."""
    preds, labels = outputs["objects"], outputs["objects_label"]
    at_config = detection_match(preds, labels, cfg.objects)
    best = best_f1([detection_match(preds, labels, dataclasses.replace(cfg.objects, threshold=float(t)))
                    for t in THRESHOLDS])
    return {"chosen": best or at_config, "config": at_config, "learnt": best is not None}


def detection_match(preds: np.ndarray, labels: np.ndarray, cfg) -> dict:
    """Object maps (F, G, G, 7), channel 0 a probability, against label maps of the same shape:
    detections decoded at cfg.threshold, each (by score, greedily) finding the nearest agent
    not yet found within MATCH_M; precision, recall, and the mean occupancy probability of
    cells with and without an agent (equal when the map cannot tell them apart)."""
    found = detected = agents = 0
    for pred, label in zip(preds, labels):
        truth, hits = decode(label, cfg, 0.5)[:, :2], decode(pred, cfg)[:, :2]
        free = np.ones(len(truth), dtype=bool)
        for xy in hits:
            dist = np.where(free, np.hypot(*(truth - xy).T), np.inf)
            if len(truth) and dist.min() <= MATCH_M:
                free[dist.argmin()] = False
        agents, detected, found = agents + len(truth), detected + len(hits), found + int((~free).sum())
    cell = labels[..., 0] > 0.5
    precision, recall = found / max(detected, 1), found / max(agents, 1)
    return {"frames": len(preds), "agents": agents, "detections": detected, "threshold": cfg.threshold,
            "precision": precision, "recall": recall, "f1": f1(precision, recall),
            "occupied_prob": float(preds[..., 0][cell].mean()) if cell.any() else float("nan"),
            "empty_prob": float(preds[..., 0][~cell].mean())}


def object_map_section(c: dict) -> list[str]:
    a, b = c["chosen"], c["config"]
    return ["## Object map", "",
            f"Over {a['frames']} validation frames holding {a['agents']} agents in the map (a detection within "
            f"{MATCH_M:g} m of an agent finds it). The detection threshold is chosen for the best F1 "
            f"({THRESHOLDS[0]:g} to {THRESHOLDS[-1]:g}) among those with a precision of at least "
            f"{MIN_PRECISION:g}, and stored in the shipped config"
            f"{'' if c['learnt'] else '; no threshold reached that, so the default stays (not learnt)'}. "
            + ("The tracker tracks the LiDAR's clusters instead (`tracker.detections` 'lidar', `m2da.lidar_objects`), "
               "so that the safety program knows where a walker goes." if c.get("tracker") == "lidar" else
               "The tracker and the safety program see only these detections."), "",
            "| threshold | detections | precision | recall |", "|---|---|---|---|",
            f"| {a['threshold']:.2f} (chosen) | {a['detections']} | {a['precision']:.2f} | {a['recall']:.2f} |",
            f"| {b['threshold']:.2f} (default) | {b['detections']} | {b['precision']:.2f} | {b['recall']:.2f} |", "",
            f"Mean occupancy probability {a['occupied_prob']:.2f} in cells with an agent, {a['empty_prob']:.3f} in "
            "empty ones.", ""]


def attention_section(scores: np.ndarray, stages: list[dict], figure: Path | None) -> list[str]:
    """The DA predictor against the synthetic target: scores (F, 4) in SALIENCY order."""
    if not len(scores):
        return []
    lines = ["## Driver attention", "",
             f"The DA predictor's map against the synthetic attention target on {len(scores)} validation frames "
             "(held-out towns); NSS at the target's cells of half its peak or more. The project asks CC >= 0.6 "
             "and KLD <= 1.0.", "",
             "| over frames | " + " | ".join(SALIENCY) + " |", "|---|" + "---|" * len(SALIENCY)]
    for name, value in (("mean", scores.mean(0)), ("median", np.median(scores, 0))):
        lines.append(f"| {name} | " + " | ".join(f"{v:.3f}" for v in value) + " |")
    if all("attention." in run["config"].get("freeze", []) or run["config"].get("da") for run in stages):
        lines += ["", "It was frozen in every stage above (`--freeze attention.` or `--da`): the driving stages did "
                  "not change it."]
    if figure is not None:
        lines += ["", f"`{figure.name}`: the front camera of four validation frames, the target over it, and the "
                  "prediction over it."]
    return [*lines, ""]


def attention_figure(model: torch.nn.Module, batches: list[tuple[dict, dict]], path: Path) -> Path | None:
    """A PNG of one frame from each of the first four batches (rows): the front camera, the
    attention target over it and the prediction over it. None without DA."""
    frames = []
    with torch.no_grad():
        for inputs, targets in batches[:4]:
            pred = model(inputs)
            if "attention" not in pred or "attention" not in targets:
                return None
            k = len(targets["traffic"]) // 2
            frames.append((inputs["front"][k].permute(1, 2, 0).numpy(), targets["attention"][k, 0].numpy(),
                           pred["attention"][k, 0].exp().numpy()))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(frames), 3, figsize=(9, 3 * len(frames)), squeeze=False)
    for row, (image, target, prediction) in zip(axes, frames):
        row[0].imshow(image)
        row[0].set_title("front camera")
        for ax, heat, title in ((row[1], target, "synthetic target"),
                                (row[2], prediction, f"prediction (CC {saliency.cc(prediction, target):.2f})")):
            ax.imshow(image)
            ax.imshow(cv2.resize(heat.astype(np.float32), image.shape[1::-1]), cmap="jet", alpha=0.5)
            ax.set_title(title)
        for ax in row:
            ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def calibration_section(calibration: dict[str, dict]) -> list[str]:
    lines = ["## Stop thresholds", "",
             "The controller stops while a head's probability is at least its threshold. Each is chosen here for the "
             f"best F1 on validation frames (from {THRESHOLDS[0]:g} to {THRESHOLDS[-1]:g}) among those with a "
             f"precision of at least {MIN_PRECISION:g}; a head without one keeps the default.", "",
             "| head | frames (positives) | threshold | precision | recall | at the default: threshold | precision "
             "| recall |", "|---|---|---|---|---|---|---|---|"]
    for name, c in calibration.items():
        a, b = c["chosen"], c["config"]
        lines.append(f"| {name.replace('_', ' ')}{'' if c['learnt'] else ' (not learnt)'} | {c['frames']} "
                     f"({c['positives']}) | {a['threshold']:.2f} | {a['precision']:.2f} | {a['recall']:.2f} | "
                     f"{b['threshold']:.2f} | {b['precision']:.2f} | {b['recall']:.2f} |")
    return lines + [""]


def confirm_section(confirm: dict, threshold: float) -> list[str]:
    def share(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f}"

    def median(x: float | None) -> str:
        return "" if x is None else f", median peak {x:.2f}"

    lines = ["### The stop sign's confirm level", "",
             f"A stop sign firing (the output at or over its threshold {threshold:.2f}) whose output falls away "
             "before it has read the confirm level is a glimpse and stops nothing. The level chosen is the highest "
             f"of {THRESHOLDS[0]:g}-{THRESHOLDS[-1]:g} that {CONFIRM_RECALL:.0%} of the validation's sign "
             f"approaches reach: runs of frames labelled with a sign (and {SIGN_EDGE_FRAMES} either side) that the "
             f"car entered moving and on which the output fired ({confirm['approaches']}"
             f"{median(confirm['approach_peak_median'])}; {confirm['missed']} more it never fired on, and "
             f"{confirm['standing']} entered standing). Glimpses, firings outside them: "
             f"{confirm['firings']}{median(confirm['firing_peak_median'])}."
             f"{'' if confirm['learnt'] else ' No level qualifies: the default is kept.'}", "",
             "| confirm | sign approaches reaching it | glimpses reaching it |", "|---|---|---|"]
    for name, c in (("chosen", confirm["chosen"]), ("default", confirm["config"])):
        lines.append(f"| {c['confirm']:.2f} ({name}) | {share(c['approaches_reaching'])} | "
                     f"{share(c['firings_reaching'])} |")
    return lines + [""]


def stand_section(stands: dict[str, dict], threshold: float) -> list[str]:
    lines = ["### The red light output by how the car stood", "",
             f"Validation frames by `light_stands` (stands under {STANDING:g} m/s); the share of the output at "
             f"or over the chosen threshold {threshold:.2f}. The expert goes on when its light turns green, so "
             "standing at green after a red is rare unless the data holds `collect --green-wait-share` frames.", "",
             "| the car | frames | median | at or over the threshold |", "|---|---|---|---|"]
    for kind, c in stands.items():
        figures = "- | -" if c["median"] is None else f"{c['median']:.2f} | {c['over']:.2f}"
        lines.append(f"| {kind} | {c['frames']} | {figures} |")
    return lines + [""]


def validation_shards(meta: dict) -> list[Path]:
    train_cfg = json.loads(meta["train_config"])
    return split_shards(tuple(Path(p) for p in train_cfg["data"]), tuple(json.loads(meta["val_towns"])))[1]


def run_summary(path: Path) -> dict:
    """A training run folder: its checkpoint metadata, model config and history."""
    meta = checkpoint.read_metadata(path / "last.safetensors")
    history = json.loads((path / "history.json").read_text())
    return {"meta": meta, "history": history, "config": json.loads(meta.get("train_config", "{}")),
            "model": checkpoint.read_config(path / "last.safetensors")}


def lineage(run: dict) -> list[dict]:
    """The run and the runs its --init weights came from, oldest first (a run folder's
    `last.safetensors` with its history beside it counts; another file ends the chain)."""
    chain = [run]
    while chain[0]["config"].get("init") and len(chain) < 10:  # 10: a cycle of --init folders must end
        folder = Path(chain[0]["config"]["init"]).parent
        if not (folder / "history.json").exists() or not (folder / "last.safetensors").exists():
            break
        chain.insert(0, run_summary(folder))
    return chain


def settings_of(model: M2DAConfig, cfg: dict) -> list[str]:
    """The `--set` settings that build `model` from today's preset and variant: a stage run
    before a preset changed needs more than it was given then. The controller is left out:
    it is not trained, and what ships is today's (see `ship`)."""
    today = variant(preset(cfg["preset"]), cfg.get("variant", "m2da")).to_dict()
    settings = []
    for section, fields in model.to_dict().items():
        for name, value in fields.items() if isinstance(fields, dict) and section != "controller" else ():
            if today[section].get(name) != value:
                text = value if isinstance(value, str) else json.dumps(value, separators=(",", ":"))
                settings.append(f"{section}.{name}={text}")
    return settings


def command_of(cfg: dict, model: M2DAConfig | None = None) -> str:
    """The run's m2da-train command; with its stored model config, the `--set` settings are
    those that rebuild that model from today's preset (see `settings_of`)."""
    args = [f"m2da-train {cfg['kind']}", "--data " + " ".join(cfg["data"]), f"--out {cfg['out']}",
            f"--preset {cfg['preset']}", f"--epochs {cfg['epochs']}", f"--batch-size {cfg['batch_size']}"]
    if cfg.get("lr"):
        args.append(f"--lr {cfg['lr']}")
    if cfg.get("da"):
        args.append(f"--da {cfg['da']}")
    if cfg.get("init"):
        args.append(f"--init {cfg['init']}")
    if cfg.get("freeze"):
        args.append("--freeze " + " ".join(cfg["freeze"]))
    if cfg.get("variant", "m2da") != "m2da":
        args.append(f"--variant {cfg['variant']}")
    if cfg.get("precision", "fp32") != "fp32":
        args.append(f"--precision {cfg['precision']}")
    if cfg.get("max_steps"):
        args.append(f"--max-steps {cfg['max_steps']}")
    if cfg.get("mix_shards", 2) != 2:
        args.append(f"--mix-shards {cfg['mix_shards']}")
    settings = settings_of(model, cfg) if model is not None else cfg.get("settings")
    if settings:
        args.append("--set " + " ".join(settings))
    return " ".join(args)


def history_table(history: list[dict], keys: list[str]) -> list[str]:
    keys = [k for k in keys if any(k in row for row in history)]
    lines = ["| epoch | " + " | ".join(keys) + " | seconds |", "|---|" + "---|" * (len(keys) + 1)]
    for row in history:
        cells = [f"{row[k]:.4g}" if isinstance(row.get(k), float) else str(row.get(k, "-")) for k in keys]
        lines.append(f"| {row['epoch']} | " + " | ".join(cells) + f" | {row['seconds']:.0f} |")
    return lines


DRIVE_KEYS = ["train_total", "val_total", "train_waypoints", "val_waypoints", "val_object_probability",
              "val_red_light", "val_stop_sign", "val_junction", "skipped_batches"]
DA_KEYS = ["train_total", "val_KLD", "val_CC", "val_SIM", "val_NSS", "skipped_batches"]


def sensitivity_section(sensitivity: dict) -> list[str]:
    lines = ["## Does it look at its inputs?", "",
             f"Spread over the frames of one validation episode, median over {sensitivity['episodes']} episodes of "
             f"{sensitivity['frames'] // sensitivity['episodes']} frames (`m2da.probe`): for features, the standard "
             "deviation over frames relative to the overall one (about 0.1-0.2 untrained, 0 when a part no longer "
             "depends on the scene); for outputs, the standard deviation over frames.", "",
             "| part | spread |", "|---|---|"]
    for key, value in sensitivity.items():
        if key not in ("frames", "episodes"):
            lines.append(f"| {key} | {value:.4f} |")
    if collapsed(sensitivity):
        lines += ["", f"**The decoder's outputs barely change with the frame (spread < {COLLAPSED}): the "
                  "waypoints follow the target point alone, and the object map and traffic heads answer the same "
                  "for every frame.**"]
    return lines + [""]


def imported_from(first: dict, out: Path) -> list[str]:
    """A line naming the checkpoint the first stage imported its weights from, when that is
    not a run folder (say, an earlier shipped checkpoint), and its card if one is kept beside
    `out` as `<out stem>_<digest 8>.md`."""
    init, digest = first["config"].get("init"), first["meta"].get("init_digest")
    if not init:
        return []
    line = f"The first stage imported its weights from `{init}`" + (f" (digest {digest[:12]})" if digest else "")
    card = out.with_name(f"{out.stem}_{digest[:8]}.md") if digest else None
    if card is not None and card.exists():
        line += f"; how those were trained is in its card, `{card.name}`"
    return [line + ".", ""]


def model_card(out: Path, drive: dict, da: dict | None, errors: dict, size_mb: float, data_summaries: list,
               sensitivity: dict, prior: dict[str, float], calibration: dict[str, dict], confirm: dict,
               stands: dict[str, dict], objects: dict, attention: list[str]) -> str:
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
    stages = lineage(drive)
    runs += [(f"driving model, stage {i} of {len(stages)}" if len(stages) > 1 else "driving model", run, DRIVE_KEYS)
             for i, run in enumerate(stages, start=1)]
    if len(stages) > 1:
        lines += [f"The driving model was trained in {len(stages)} stages, each starting from the weights "
                  "the one before it ended with (`--init`).", ""]
    lines += imported_from(stages[0], out)
    for title, run, keys in runs:
        wall = sum(r["seconds"] for r in run["history"])
        lines += [f"### {title}", "", f"`{command_of(run['config'], run['model'])}`", "",
                  f"Wall time {wall / 60:.1f} min on this machine.", "", *history_table(run["history"], keys), ""]
    lines += ["Always predicting the validation label frequency gives a BCE of " + ", ".join(
        f"{prior[name]:.3f} ({name.replace('_', ' ')})" for name in TRAFFIC) + ": a traffic head at or above "
        "that has not learnt its label.", ""]
    lines += [*sensitivity_section(sensitivity), *attention, *calibration_section(calibration),
              *confirm_section(confirm, calibration["stop_sign"]["chosen"]["threshold"]),
              *stand_section(stands, calibration["red_light"]["chosen"]["threshold"]), *object_map_section(objects),
              "## What int8 storage and bf16 inference cost", "",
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


def calibrate(model: torch.nn.Module, shards: list[Path], confirm: float) -> tuple[dict, dict, dict, dict]:
    """The model over at most CALIBRATION_PER_EPISODE frames of each validation shard, and the
    levels chosen on them: `validation_outputs`, the stop thresholds (`calibrate_stops`), the
    stop sign's confirm level (`calibrate_confirm`, against `confirm`) and the object map's
    threshold (`calibrate_objects`). The outputs gain each frame's 'episode' and 'speed'
    (`calibration_frames`)."""
    outputs = validation_outputs(model, episode_batches(shards, model.cfg, len(shards), CALIBRATION_PER_EPISODE))
    outputs["episode"], outputs["speed"] = calibration_frames(shards)
    stops = calibrate_stops(outputs, model.cfg)
    confirm = calibrate_confirm(outputs["traffic"][:, 1], outputs["traffic_label"][:, 1], outputs["episode"],
                                outputs["speed"], stops["stop_sign"]["chosen"]["threshold"], confirm)
    return outputs, stops, confirm, calibrate_objects(outputs, model.cfg)


def ship(drive_run: Path, out: Path, da_run: Path | None = None) -> tuple[Path, Path]:
    drive = run_summary(drive_run)
    da = run_summary(da_run) if da_run else None
    model, cfg = checkpoint.load(drive_run / "last.safetensors")
    model.eval()
    meta = {k: drive["meta"][k] for k in ("kind", "epoch", "preset", "data", "frames", "val_towns", "validation",
                                          "train_config", "wall_s") if k in drive["meta"]}
    meta.update(trained="true", source_digest=checkpoint.digest(drive_run / "last.safetensors"))
    if da:
        meta["da_validation"] = da["meta"]["validation"]
    held = validation_shards(drive["meta"])
    batches, prior = episode_batches(held, cfg, episodes=CARD_FRAMES // 8), label_frequency_bce(held)
    sensitivity = input_sensitivity(model, batches)
    meta["input_sensitivity"] = json.dumps(sensitivity)
    outputs, calibration, confirm, objects = calibrate(model, held, ControllerConfig().stop_sign_confirm)
    thresholds = {f"{name}_threshold": c["chosen"]["threshold"] for name, c in calibration.items()}
    lidar = not objects["learnt"] and "lidar" in model.cfg.fusion.views  # track the LiDAR's clusters instead
    objects["tracker"] = "lidar" if lidar else "object_map"
    model.cfg = model.cfg.replace(controller=dataclasses.replace(ControllerConfig(), **thresholds,
                                                                 stop_sign_confirm=confirm["chosen"]["confirm"]),
                                  objects={"threshold": objects["chosen"]["threshold"]},
                                  tracker=LIDAR_TRACKING if lidar else {})
    stands = red_light_by_stand(outputs, thresholds["red_light_threshold"])
    meta["stop_calibration"], meta["object_map"] = json.dumps(calibration), json.dumps(objects)
    meta["stop_sign_confirm"] = json.dumps(confirm)
    meta["red_light_by_stand"] = json.dumps(stands)
    checkpoint.save(out, model, meta, weights="int8")
    shipped, _ = checkpoint.load(out)
    shipped.eval()
    bf16 = for_inference(copy.deepcopy(shipped), "bf16")
    errors = {"int8 weights, fp32": compare(model, shipped, batches),
              "int8 weights, bf16 (the service, where bf16 is native)": compare(model, bf16, batches)}
    summaries = []
    for folder in json.loads(drive["meta"]["data"]):
        s = json.loads((Path(folder) / "summary.json").read_text()) if (Path(folder) / "summary.json").exists() \
            else {}
        summaries.append({"folder": folder, "frames": s.get("frames", "?"), "shards": s.get("shards", "?"),
                          "towns": ", ".join(sorted(s.get("frames_by_town", {}))) or "?"})
    figure = attention_figure(shipped, batches, out.with_name(f"{out.stem}_attention.png"))
    attention = attention_section(outputs["attention"], lineage(drive), figure)
    card = out.with_suffix(".md")
    card.write_text(model_card(out, drive, da, errors, out.stat().st_size / 1e6, summaries, sensitivity, prior,
                                calibration, confirm, stands, json.loads(meta["object_map"]), attention))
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
