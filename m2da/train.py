"""One training step of M2DA: AdamW with two learning rates, a cosine schedule, the paper's loss.

The datasets and the `m2da-train` command come with the training issue; this module is
what they call per batch.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from . import objects
from .config import OptimConfig
from .losses import m2da_loss
from .model import M2DA


def build_optimizer(model: M2DA, cfg: OptimConfig) -> torch.optim.AdamW:
    """AdamW: cfg.lr for the transformer, fusion and heads, cfg.backbone_lr for the encoders."""
    groups = model.parameter_groups()
    return torch.optim.AdamW([{"params": groups["transformer"], "lr": cfg.lr, "name": "transformer"},
                              {"params": groups["backbone"], "lr": cfg.backbone_lr, "name": "backbone"}],
                             weight_decay=cfg.weight_decay)


def build_scheduler(optimizer: torch.optim.Optimizer, cfg: OptimConfig, steps_per_epoch: int):
    """Linear warm-up for cfg.warmup_epochs, then cosine decay to 0 at cfg.epochs (stepped per batch)."""
    warmup, total = cfg.warmup_epochs * steps_per_epoch, max(cfg.epochs * steps_per_epoch, 1)

    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        return 0.5 * (1 + math.cos(math.pi * min(step - warmup, total - warmup) / max(total - warmup, 1)))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def train_step(model: M2DA, inputs: dict, targets: dict, optimizer: torch.optim.Optimizer,
               scheduler=None, grad_clip: float | None = None, domain: str = "sim") -> dict[str, float]:
    """Forward, loss, backward, clip, step. Returns every loss term as a float."""
    model.train()
    terms = m2da_loss(model(inputs, domain=domain), targets, model.cfg.loss)
    optimizer.zero_grad(set_to_none=True)
    terms["total"].backward()
    if grad_clip:
        torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
    optimizer.step()
    if scheduler is not None:
        scheduler.step()
    return {k: float(v.detach()) for k, v in terms.items()}


def example_targets(model: M2DA, batch: int = 1, seed: int = 0) -> dict[str, torch.Tensor]:
    """Valid random labels for `model.example_inputs`: a straight-ish plan, a few agents, a
    traffic state and a Gaussian attention target. For tests and benchmarks."""
    rng = np.random.default_rng(seed)
    cfg = model.cfg
    w = cfg.heads.waypoints
    steps = np.linspace(1, w, w)[None, :, None] * np.array([2.0, 0.0]) + rng.normal(0, 0.2, (batch, w, 2))
    maps = []
    for _ in range(batch):
        n = rng.integers(1, 5)
        agents = np.column_stack([rng.uniform(cfg.objects.x_min, cfg.objects.x_max, n),
                                  rng.uniform(cfg.objects.y_min, cfg.objects.y_max, n),
                                  rng.uniform(-np.pi, np.pi, n), rng.uniform(3.5, 5.0, n),
                                  rng.uniform(1.6, 2.1, n), rng.uniform(0, 6, n)])
        maps.append(objects.encode(agents, cfg.objects))
    size = cfg.camera.front_crop
    yy, xx = np.mgrid[0:size, 0:size] / size
    centre = rng.uniform(0.3, 0.7, (batch, 2))
    attention = np.exp(-((yy[None] - centre[:, :1, None]) ** 2 + (xx[None] - centre[:, 1:, None]) ** 2) / 0.02)
    return {"waypoints": torch.tensor(steps, dtype=torch.float32),
            "objects": torch.tensor(np.stack(maps)),
            "traffic": torch.tensor(rng.integers(0, 2, (batch, 3)), dtype=torch.float32),
            "attention": torch.tensor(attention[:, None], dtype=torch.float32)}
