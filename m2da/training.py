"""`m2da-train`: train the DA predictor, then the driving model, on expert shards.

    m2da-train attention --data data/train --preset lite --out runs/da
    m2da-train drive --data data/train --preset lite --da runs/da/last.safetensors --out runs/drive
    m2da-train drive --data data/a data/b ...                      # several collect folders as one dataset
    torchrun --nproc_per_node 2 -m m2da.training drive ...        # DDP (gloo on CPU, nccl on GPU)

attention: SGD (lr 0.02, momentum 0.9, weight decay 1e-4), learning rate x0.8 per epoch,
loss 0.9 KLD - 0.1 CC - 0.1 SIM; only the DA predictor learns. drive: AdamW (5e-4
transformer, 2e-4 backbones), cosine schedule, the paper's loss weights, augmentation; with
--da the trained DA predictor is loaded and frozen; --init imports every tensor of another
checkpoint whose name and shape fit (and --freeze PREFIX keeps those parts fixed).

Both validate each epoch on the shards of the held-out towns (--val-towns; by default the
last town in the data), keep `last.safetensors` (weights) and `last.state.pt` (optimizer,
schedule, epoch, history) in --out, resume from them with --resume, and draw `curves.png`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from tqdm import tqdm

from . import checkpoint, saliency
from .ablations import VARIANTS, variant
from .config import PRESETS, override, preset
from .dataset import CACHE_SHARDS, GazeSamples, ShardBatches, ShardDataset
from .gaze_data import DATASETS
from .losses import attention_loss, attention_terms, m2da_loss
from .model import M2DA, build
from .train import build_optimizer, build_scheduler

KINDS = ("attention", "drive")
PRECISIONS = ("fp32", "bf16")
MAX_SKIPPED = 20  # batches with non-finite gradients an epoch may skip


@dataclass
class TrainConfig:
    """One training run. data: folders of shards (each with its manifest.json); val_towns:
    towns held out for validation (default: the data's last town); max_steps: stop each
    epoch early (tests, smoke runs)."""

    kind: str
    data: tuple[Path, ...]
    out: Path
    preset: str = "lite"
    epochs: int = 10
    batch_size: int = 8
    lr: float | None = None
    val_towns: tuple[int, ...] = ()
    resume: bool = False
    init: Path | None = None
    freeze: tuple[str, ...] = ()
    da: Path | None = None
    seed: int = 0
    threads: int = 0
    max_steps: int = 0
    domain: str = "sim"
    variant: str = "m2da"  # m2da.ablations: the model variant (inputs, DA, LVAFusion) of an ablation
    precision: str = "fp32"  # "bf16": forward and backward under bf16 autocast (GPUs, AMX CPUs)
    gaze: tuple[tuple[str, Path], ...] = ()  # attention: (dataset name, root) of public DA datasets
    settings: tuple[str, ...] = ()  # 'SECTION.FIELD=VALUE' changes to the preset (m2da.config.override)
    mix_shards: int = 2  # training batches drawn from this many shards at a time; 0: uniformly, all in memory

    def __post_init__(self):
        self.data = (Path(self.data),) if isinstance(self.data, (str, Path)) else tuple(map(Path, self.data))
        if self.kind not in KINDS:
            raise ValueError(f"kind={self.kind!r}: expected one of {KINDS}")
        if self.preset not in PRESETS:
            raise ValueError(f"preset={self.preset!r}: expected one of {PRESETS}")
        if self.variant not in VARIANTS:
            raise ValueError(f"variant={self.variant!r}: expected one of {sorted(VARIANTS)}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision={self.precision!r}: expected one of {PRECISIONS}")
        if self.mix_shards < 0:
            raise ValueError(f"mix_shards={self.mix_shards}: expected >= 0 (0: uniform batches over all shards)")
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(f"epochs={self.epochs}, batch_size={self.batch_size}: expected >= 1")
        bad = [name for name, _ in self.gaze if name not in DATASETS]
        if bad or (self.gaze and self.kind != "attention"):
            raise ValueError(f"gaze datasets {bad or [n for n, _ in self.gaze]}: expected names among "
                             f"{sorted(DATASETS)}, for the attention command only")


def split_shards(data: tuple[Path, ...], val_towns: tuple[int, ...]) -> tuple[list[Path], list[Path], tuple[int, ...]]:
    """Training and validation shards of one or more collect folders, by town."""
    episodes = []
    for folder in data:
        manifest = Path(folder) / "manifest.json"
        if not manifest.exists():
            raise ValueError(f"data folder {str(folder)!r} has no manifest.json (make it with m2da-sim collect)")
        episodes += [(Path(folder) / e["shard"], e["town"]) for e in json.loads(manifest.read_text())["episodes"]
                     if e["shard"]]
    towns = sorted({town for _, town in episodes})
    if not towns:
        raise ValueError(f"data folders {[str(f) for f in data]} hold no frames")
    val = tuple(val_towns) or (towns[-1],)
    train = [path for path, town in episodes if town not in val]
    held = [path for path, town in episodes if town in val]
    if not train or not held:
        raise ValueError(f"towns {towns} with validation towns {list(val)}: need shards on both sides")
    return train, held, val


STARTS_FROM = {"traffic_signals.": "signals."}  # a part a checkpoint may lack -> the part copied in its place


def import_compatible(model: M2DA, path: Path, prefix: str = "") -> list[str]:
    """Copy every tensor of checkpoint `path` whose name (starting with prefix) and shape fit;
    a part it lacks takes its `STARTS_FROM` part's tensors. Returns the names filled."""
    other, _ = checkpoint.load(path)
    theirs, mine = other.state_dict(), model.state_dict()
    for own, source in STARTS_FROM.items():
        if not any(k.startswith(own) for k in theirs):
            theirs.update({own + k[len(source):]: v for k, v in list(theirs.items()) if k.startswith(source)})
    taken = [k for k, v in theirs.items() if k.startswith(prefix) and k in mine and mine[k].shape == v.shape]
    model.load_state_dict({**mine, **{k: theirs[k] for k in taken}})
    return taken


def frozen_parts(model: torch.nn.Module) -> list[torch.nn.Module]:
    """The largest submodules none of whose parameters learn (`--freeze`, `--da`)."""
    parts = []
    for child in model.children():
        params = list(child.parameters())
        if params and not any(p.requires_grad for p in params):
            parts.append(child)
        elif any(not p.requires_grad for p in params):
            parts += frozen_parts(child)
    return parts


class Run:
    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg
        self.rank, self.world = int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))
        if self.world > 1 and not dist.is_initialized():
            dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        self.device = torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}" if torch.cuda.is_available()
                                   else "cpu")
        self.out = Path(cfg.out)
        self.train_paths, self.val_paths, self.val_towns = split_shards(cfg.data, cfg.val_towns)
        torch.manual_seed(cfg.seed)
        self.model = build(variant(override(preset(cfg.preset), *cfg.settings), cfg.variant))
        if (cfg.kind == "attention" or cfg.da) and self.model.attention is None:
            raise ValueError(f"preset {cfg.preset!r}, variant {cfg.variant!r} has no DA predictor to "
                             f"{'train' if cfg.kind == 'attention' else 'load (drop --da)'}")
        self.notes = []
        self.init_digest = checkpoint.digest(cfg.init) if cfg.init else None
        if cfg.init:
            self.notes.append(f"imported {len(import_compatible(self.model, cfg.init))} tensors from {cfg.init}")
        if cfg.da:
            taken = import_compatible(self.model, cfg.da, "attention.")
            self.notes.append(f"DA predictor from {cfg.da} ({len(taken)} tensors), frozen")
        frozen = (*cfg.freeze, "attention.") if cfg.da else cfg.freeze
        for name, p in self.model.named_parameters():
            if cfg.kind == "attention":
                p.requires_grad_(name.startswith("attention."))
            elif name.startswith(frozen):
                p.requires_grad_(False)
        self.model.to(self.device, memory_format=torch.channels_last)  # faster convolutions (mkldnn, cuDNN)
        self.train_set = ShardDataset(self.train_paths, self.model.cfg, augment=cfg.kind == "drive", seed=cfg.seed,
                                      cache_shards=cfg.mix_shards and max(CACHE_SHARDS, cfg.mix_shards + 1))
        self.val_set = ShardDataset(self.val_paths, self.model.cfg)
        self.gaze = {}  # domain -> (train, validation) samples; the last tenth of each is held out
        for name, root in cfg.gaze:
            data = DATASETS[name](root)
            cut = max(1, len(data) // 10)
            self.gaze[name] = (GazeSamples(data, self.model.cfg, list(range(len(data) - cut))),
                               GazeSamples(data, self.model.cfg, list(range(len(data) - cut, len(data)))))
            self.notes.append(f"{name}: {len(data) - cut} training and {cut} validation frames from {root}")
        self.steps_per_epoch = self._steps(0)
        if self.steps_per_epoch == 0:
            raise ValueError(f"{len(self.train_set)} training frames make no batch of {cfg.batch_size} "
                             f"in each of {self.world} process(es)")
        self.optimizer, self.scheduler = self._optimizer()
        # find_unused_parameters: the mask token only takes part when a token is masked
        self.net = torch.nn.parallel.DistributedDataParallel(self.model, find_unused_parameters=True) \
            if self.world > 1 else self.model
        self.epoch, self.history = 0, []
        if cfg.resume and (self.out / "last.state.pt").exists():
            self._resume()

    def _steps(self, epoch: int) -> int:
        """Steps of an epoch: the fewest batches any process has (DDP steps in lockstep)."""
        steps = len(ShardBatches(self.train_set, self.cfg.batch_size, self.cfg.seed + epoch, self.rank, self.world,
                                 mix=self.cfg.mix_shards))
        if self.world > 1:
            t = torch.tensor([steps])
            dist.all_reduce(t, op=dist.ReduceOp.MIN)
            steps = int(t)
        return min(steps, self.cfg.max_steps) if self.cfg.max_steps else steps

    def _optimizer(self):
        cfg, model = self.cfg, self.model
        if cfg.kind == "attention":
            opt = torch.optim.SGD([p for p in model.attention.parameters() if p.requires_grad], lr=cfg.lr or 0.02,
                                  momentum=0.9, weight_decay=1e-4)
            return opt, torch.optim.lr_scheduler.ExponentialLR(opt, 0.8)  # stepped per epoch
        ocfg = model.cfg.optim
        if cfg.lr:
            ocfg = type(ocfg)(**{**vars(ocfg), "lr": cfg.lr, "backbone_lr": cfg.lr * ocfg.backbone_lr / ocfg.lr})
        ocfg = type(ocfg)(**{**vars(ocfg), "epochs": cfg.epochs})
        opt = build_optimizer(model, ocfg)
        for group in opt.param_groups:
            group["params"] = [p for p in group["params"] if p.requires_grad]
        opt.param_groups = [g for g in opt.param_groups if g["params"]]
        return opt, build_scheduler(opt, ocfg, self.steps_per_epoch)  # stepped per batch

    def _resume(self) -> None:
        state = torch.load(self.out / "last.state.pt", weights_only=True)
        model, _ = checkpoint.load(self.out / "last.safetensors", expect=self.model.cfg)
        self.model.load_state_dict(model.state_dict())
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.epoch, self.history = int(state["epoch"]), json.loads(state["history"])
        self.notes.append(f"resumed after epoch {self.epoch}")

    def loss(self, inputs: dict, targets: dict, net: torch.nn.Module, domain: str | None = None) -> dict:
        """net: the DDP wrapper in training, the bare model in validation (which only rank 0
        runs: a DDP forward there would wait for the others to broadcast buffers)."""
        domain = domain or self.cfg.domain
        autocast = torch.autocast(self.device.type, torch.bfloat16, enabled=self.cfg.precision == "bf16")
        if self.cfg.kind == "drive":
            with autocast:
                outputs = net(inputs, domain=domain)  # M2DA.forward returns fp32 outputs
            return m2da_loss(outputs, targets, self.model.cfg.loss)
        m = self.model
        size = tuple(m.cfg.attention.input_size)
        front = torch.nn.functional.interpolate(inputs["front"], size=size, mode="bilinear", antialias=True)
        with autocast:
            log_prob, _ = m.attention(m.normalize(front), None, domain)
        log_prob = log_prob.float()
        terms = attention_terms(log_prob, targets["attention"])
        terms["total"] = attention_loss(terms, m.cfg.loss)
        terms["log_prob"] = log_prob
        return terms

    def train_epoch(self) -> dict[str, float]:
        self.net.train()
        for part in frozen_parts(self.model):  # batch-norm statistics, dropout and token masks stay as trained
            part.eval()
        sums: dict[str, float] = {}
        batches = ShardBatches(self.train_set, self.cfg.batch_size, self.cfg.seed + self.epoch, self.rank,
                               self.world, mix=self.cfg.mix_shards)
        loader = torch.utils.data.DataLoader(self.train_set, batch_sampler=batches, num_workers=0)
        steps = self._steps(self.epoch)
        bar = tqdm(loader, total=steps, desc=f"{self.cfg.kind} epoch {self.epoch + 1}", disable=self.rank != 0,
                   leave=False)
        n = skipped = 0
        gaze = {name: _cycle(torch.utils.data.DataLoader(train, self.cfg.batch_size, shuffle=True))
                for name, (train, _) in self.gaze.items()}
        for batch in _interleave(bar, gaze, self.cfg.domain):
            domain, inputs, targets = batch
            inputs = {k: v.to(self.device) for k, v in inputs.items()}
            targets = {k: v.to(self.device) for k, v in targets.items()}
            terms = self.loss(inputs, targets, self.net, domain)
            self.optimizer.zero_grad(set_to_none=True)
            terms["total"].backward()
            norm = torch.nn.utils.clip_grad_norm_([p for p in self.model.parameters() if p.requires_grad],
                                                  self.model.cfg.optim.grad_clip)
            if not torch.isfinite(norm):  # a bad batch must not poison the weights: skip it, say so
                skipped += 1
                self.optimizer.zero_grad(set_to_none=True)
                if skipped > MAX_SKIPPED:
                    raise FloatingPointError(f"epoch {self.epoch + 1}: {skipped} batches gave non-finite gradients")
                continue
            self.optimizer.step()
            if self.cfg.kind == "drive":
                self.scheduler.step()
            if domain != self.cfg.domain:
                continue  # counted per domain in validation; an epoch is counted in simulator batches
            for k, v in terms.items():
                if k != "log_prob":
                    sums[k] = sums.get(k, 0.0) + float(v.detach())
            n += 1
            bar.set_postfix(loss=f"{float(terms['total'].detach()):.3f}")
            if n >= steps:
                break
        if self.cfg.kind == "attention":
            self.scheduler.step()
        return {**{f"train_{k}": v / max(n, 1) for k, v in sums.items()}, "skipped_batches": skipped}

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        self.model.eval()
        sums, n, metrics = {}, 0, {"KLD": [], "CC": [], "SIM": [], "NSS": []}
        batches = ShardBatches(self.val_set, self.cfg.batch_size, 0, drop_last=False)
        for inputs, targets in torch.utils.data.DataLoader(self.val_set, batch_sampler=batches):
            inputs = {k: v.to(self.device) for k, v in inputs.items()}
            targets = {k: v.to(self.device) for k, v in targets.items()}
            terms = self.loss(inputs, targets, self.model)
            for k, v in terms.items():
                if k != "log_prob":
                    sums[k] = sums.get(k, 0.0) + float(v) * len(targets["traffic"])
            n += len(targets["traffic"])
            if "log_prob" in terms:
                _add_saliency(metrics, terms["log_prob"], targets["attention"])
        out = {f"val_{k}": v / max(n, 1) for k, v in sums.items()}
        out.update({f"val_{k}": float(np.mean(v)) for k, v in metrics.items() if v})
        for name, (_, val) in self.gaze.items():
            out.update({f"val_{name}_{k}": v for k, v in self.saliency_metrics(val, name).items()})
        return out

    def saliency_metrics(self, samples, domain: str) -> dict[str, float]:
        """KLD, CC, SIM, NSS of the DA predictor over a dataset of (front, attention) samples."""
        metrics = {"KLD": [], "CC": [], "SIM": [], "NSS": []}
        for inputs, targets in torch.utils.data.DataLoader(samples, self.cfg.batch_size):
            terms = self.loss({k: v.to(self.device) for k, v in inputs.items()},
                              {k: v.to(self.device) for k, v in targets.items()}, self.model, domain)
            _add_saliency(metrics, terms["log_prob"], targets["attention"])
        return {k: float(np.mean(v)) for k, v in metrics.items()}

    def save(self, row: dict) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        meta = {"trained": "true", "kind": self.cfg.kind, "epoch": str(self.epoch), "preset": self.cfg.preset,
                "data": json.dumps([str(f) for f in self.cfg.data]), "frames": str(len(self.train_set)),
                "val_towns": json.dumps(list(self.val_towns)), "validation": json.dumps(row),
                "train_config": json.dumps(dataclasses.asdict(self.cfg), default=str),
                "wall_s": f"{sum(r['seconds'] for r in self.history):.0f}"}
        if self.init_digest:
            meta["init_digest"] = self.init_digest
        checkpoint.save(self.out / "last.safetensors", self.model, meta)
        torch.save({"optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
                    "epoch": self.epoch, "history": json.dumps(self.history)}, self.out / "last.state.pt")
        (self.out / "history.json").write_text(json.dumps(self.history, indent=1))
        plot_curves(self.history, self.out / "curves.png", f"m2da-train {self.cfg.kind} ({self.cfg.preset})")

    def run(self) -> list[dict]:
        for note in self.notes:
            self.log(note)
        self.log(f"{len(self.train_set)} training frames, {len(self.val_set)} validation frames (towns "
                 f"{list(self.val_towns)}), {self.steps_per_epoch} steps an epoch, {self.world} process(es)")
        while self.epoch < self.cfg.epochs:
            t0 = time.time()
            row = {"epoch": self.epoch + 1, **self.train_epoch()}
            if self.rank == 0:
                row.update(self.validate())
            row["seconds"] = time.time() - t0
            self.epoch += 1
            self.history.append(row)
            if self.rank == 0:
                self.save(row)
                self.log(" ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()))
        if self.world > 1:
            dist.barrier()
        return self.history

    def log(self, text: str) -> None:
        if self.rank == 0:
            print(f"m2da-train: {text}", flush=True)


def _add_saliency(metrics: dict[str, list], log_prob: torch.Tensor, target: torch.Tensor) -> None:
    """Append each sample's KLD, CC, SIM and NSS (`saliency.scores`)."""
    for pred, gt in zip(log_prob.exp().cpu().numpy()[:, 0], target.cpu().numpy()[:, 0]):
        for name, value in saliency.scores(pred, gt).items():
            metrics[name].append(value)


def _cycle(loader):
    while True:
        yield from loader


def _interleave(sim_batches, gaze: dict, sim_domain: str):
    """(domain, inputs, targets): each simulator batch, then one batch of each gaze dataset."""
    for inputs, targets in sim_batches:
        yield sim_domain, inputs, targets
        for name, batches in gaze.items():
            yield (name, *next(batches))


def plot_curves(history: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted({k.removeprefix("train_").removeprefix("val_") for row in history for k in row
                   if k.startswith(("train_", "val_"))})
    cols = min(4, len(keys))
    rows = math.ceil(len(keys) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False)
    epochs = [r["epoch"] for r in history]
    for ax, key in zip(axes.flat, keys):
        for split in ("train", "val"):
            values = [r.get(f"{split}_{key}", math.nan) for r in history]
            if not all(math.isnan(v) for v in values):
                ax.plot(epochs, values, marker="o", label=split)
        ax.set_title(key, fontsize=9)
        ax.legend(fontsize=7)
    for ax in axes.flat[len(keys):]:
        ax.axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="m2da-train", description=__doc__.splitlines()[0])
    parser.add_argument("kind", choices=KINDS)
    parser.add_argument("--data", type=Path, nargs="+", required=True, help="folders made by m2da-sim collect")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--preset", choices=PRESETS, default="lite")
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--lr", type=float, help="base learning rate (default: the paper's)")
    parser.add_argument("--val-towns", type=int, nargs="+", default=[])
    parser.add_argument("--resume", action="store_true", help="continue from --out's last checkpoint")
    parser.add_argument("--init", type=Path, help="import compatible weights from this checkpoint")
    parser.add_argument("--freeze", nargs="+", default=[], metavar="PREFIX",
                        help="parameter name prefixes to keep fixed, e.g. camera_encoder.")
    parser.add_argument("--da", type=Path, help="drive: a trained DA predictor checkpoint, loaded and frozen")
    parser.add_argument("--gaze", nargs="+", default=[], metavar="NAME=ROOT",
                        help="attention: public DA datasets too, e.g. dreyeve=/data/DREYEVE (names: dreyeve, bdda, "
                             "dada), each its own domain")
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--variant", choices=sorted(VARIANTS), default="m2da",
                        help="an ablation's model: its inputs, DA and LVAFusion (see m2da/ablations.py)")
    parser.add_argument("--precision", choices=PRECISIONS, default="fp32",
                        help="bf16: autocast, for GPUs and AMX CPUs (10x slower on a CPU without AVX512-BF16)")
    parser.add_argument("--max-steps", type=int, default=0, help="at most this many steps an epoch (0: all)")
    parser.add_argument("--mix-shards", type=int, default=2, metavar="N",
                        help="draw training batches from N shards at a time (0: uniformly, every shard in memory)")
    parser.add_argument("--set", nargs="+", default=[], metavar="SECTION.FIELD=VALUE", dest="settings",
                        help="change the preset's config, e.g. heads.object_bev=0 (value read as JSON)")
    args = parser.parse_args(argv)
    gaze = []
    for item in args.gaze:
        name, sep, root = item.partition("=")
        if not sep:
            parser.error(f"--gaze {item!r}: expected NAME=ROOT")
        gaze.append((name, Path(root)))
    try:
        cfg = TrainConfig(args.kind, tuple(args.data), args.out, args.preset, args.epochs, args.batch_size, args.lr,
                          tuple(args.val_towns), args.resume, args.init, tuple(args.freeze), args.da,
                          threads=args.threads, max_steps=args.max_steps, variant=args.variant,
                          precision=args.precision,
                          gaze=tuple(gaze), settings=tuple(args.settings),
                          mix_shards=args.mix_shards)
        Run(cfg).run()
    except (ValueError, checkpoint.CheckpointError) as exc:
        print(f"m2da-train: {exc}", file=sys.stderr)
        return 2
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main())
