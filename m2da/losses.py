"""Training losses (paper's appendix, weights in `LossConfig`).

Every term is returned on its own so a test, a log or a curve can see each move:
waypoints, object_probability, object_<attribute> for the six attributes, red_light,
stop_sign, junction, attention_kld / _cc / _sim, and the weighted `total`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .config import OBJECT_PROBABILITY_LOSSES, LossConfig, ObjectMapConfig

ATTRIBUTES = ObjectMapConfig.channels[1:]  # dx, dy, yaw, length, width, speed
EPS = 2.2204e-16


def object_map_loss(pred: torch.Tensor, target: torch.Tensor, form: str = "balanced_bce") -> dict[str, torch.Tensor]:
    """pred, target: (B, G, G, 7); pred channel 0 a logit, target channel 0 in {0, 1}.

    Probability, by `form` (`LossConfig.object_probability`):
    - "balanced_bce": binary cross-entropy averaged over positive and over negative cells
      separately, then the two averaged, so a map of mostly empty cells still learns agents.
      With 0.3 agents a frame in 400 cells it weighs a positive about 1,000 times a negative,
      and the probabilities it learns are far from calibrated.
    - "focal": CenterNet's penalty-reduced focal loss (`focal_occupancy`).
    Attributes: L1 on channel c over the positive cells, one term per channel (the channel
    axis is the last one; a cell index never selects an attribute).
    """
    occupied = target[..., 0] > 0.5
    zero = pred.sum() * 0
    if form == "focal":
        terms = {"object_probability": focal_occupancy(pred[..., 0], occupied)}
    elif form == "balanced_bce":
        bce = F.binary_cross_entropy_with_logits(pred[..., 0], target[..., 0], reduction="none")
        pos = bce[occupied].mean() if occupied.any() else zero
        neg = bce[~occupied].mean() if (~occupied).any() else zero
        terms = {"object_probability": 0.5 * (pos + neg)}
    else:
        raise ValueError(f"object probability loss {form!r}: expected one of {OBJECT_PROBABILITY_LOSSES}")
    for c, name in enumerate(ATTRIBUTES, start=1):
        terms[f"object_{name}"] = (pred[..., c][occupied] - target[..., c][occupied]).abs().mean() \
            if occupied.any() else zero
    return terms


def focal_occupancy(logit: torch.Tensor, occupied: torch.Tensor, alpha: float = 2.0, beta: float = 4.0,
                    radius: int = 2) -> torch.Tensor:
    """logit (B, G, G), occupied (B, G, G) bool -> CenterNet's focal loss (Zhou et al. 2019),
    summed over cells and divided by the batch's positive cells (at least 1).

    positive cells: -(1 - p)^alpha log p; other cells: -(1 - h)^beta p^alpha log(1 - p),
    h the largest exp(-d^2 / 2) over positive cells within `radius` cells (d in cells), so a
    near miss costs less than a detection far from any agent.
    """
    b, g, _ = logit.shape
    k = torch.arange(-radius, radius + 1, dtype=logit.dtype, device=logit.device)
    kernel = torch.exp(-(k[:, None] ** 2 + k[None] ** 2) / 2).flatten()
    patches = F.unfold(occupied[:, None].to(logit.dtype), 2 * radius + 1, padding=radius)  # (B, K*K, G*G)
    heat = (patches * kernel[None, :, None]).amax(1).view(b, g, g)
    log_p, log_not_p = F.logsigmoid(logit), F.logsigmoid(-logit)
    p = log_p.exp()
    pos = -((1 - p) ** alpha * log_p)[occupied].sum()
    neg = -((1 - heat) ** beta * p ** alpha * log_not_p)[~occupied].sum()
    return (pos + neg) / occupied.sum().clamp(min=1)


def attention_terms(log_prob: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
    """log_prob: (B, 1, H, W) predicted log-probability; target: (B, 1, H, W) non-negative map.

    Differentiable KLD(target || pred), CC and SIM, batch means, as the metrics define them.
    """
    b = log_prob.shape[0]
    p = log_prob.exp().reshape(b, -1)
    g = target.reshape(b, -1).to(p.dtype)
    g = g / (g.sum(1, keepdim=True) + EPS)
    kld = (g * torch.log(EPS + g / (p + EPS))).sum(1)
    pc, gc = p - p.mean(1, keepdim=True), g - g.mean(1, keepdim=True)
    # EPS inside the root: sqrt'(0) is infinite, and a flat map (gc = 0) would make the gradient NaN
    cc = (pc * gc).sum(1) / (pc.square().sum(1) * gc.square().sum(1) + EPS).sqrt()

    def unit_sum(m):
        lo, hi = m.amin(1, keepdim=True), m.amax(1, keepdim=True)
        m = (m - lo) / (hi - lo + EPS)
        return m / (m.sum(1, keepdim=True) + EPS)

    sim = torch.minimum(unit_sum(p), unit_sum(g)).sum(1)
    return {"attention_kld": kld.mean(), "attention_cc": cc.mean(), "attention_sim": sim.mean()}


def attention_loss(terms: dict[str, torch.Tensor], cfg: LossConfig) -> torch.Tensor:
    """0.9 KLD - 0.1 CC - 0.1 SIM (weights from cfg)."""
    return cfg.kld * terms["attention_kld"] - cfg.cc * terms["attention_cc"] - cfg.sim * terms["attention_sim"]


def m2da_loss(outputs: dict[str, torch.Tensor], targets: dict[str, torch.Tensor],
              cfg: LossConfig) -> dict[str, torch.Tensor]:
    """All loss terms and their weighted 'total'.

    targets: 'waypoints' (B, W, 2) m; 'objects' (B, G, G, 7); 'traffic' (B, 3) in {0, 1}
    (red light, stop sign, junction); optional 'attention' (B, 1, H, W) saliency target,
    used only when the model predicted attention.
    """
    terms = {"waypoints": (outputs["waypoints"] - targets["waypoints"]).abs().mean()}
    terms.update(object_map_loss(outputs["objects"], targets["objects"], cfg.object_probability))
    bce = F.binary_cross_entropy_with_logits(outputs["traffic"], targets["traffic"].float(), reduction="none")
    terms.update(red_light=bce[:, 0].mean(), stop_sign=bce[:, 1].mean(), junction=bce[:, 2].mean())
    objects = sum(v for k, v in terms.items() if k.startswith("object_"))
    traffic = cfg.red_light * terms["red_light"] + cfg.stop_sign * terms["stop_sign"] \
        + cfg.junction * terms["junction"]
    total = cfg.waypoints * terms["waypoints"] + cfg.objects * objects + cfg.traffic * traffic
    if "attention" in outputs and "attention" in targets:
        terms.update(attention_terms(outputs["attention"], targets["attention"]))
        total = total + cfg.attention * attention_loss(terms, cfg)
    terms["total"] = total
    return terms
