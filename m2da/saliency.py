"""Saliency metrics as the MIT/Tuebingen saliency benchmark defines them (numpy only).

`pred` is a saliency map (any non-negative scale), `gt` a ground-truth density map and
`fixations` a binary fixation map, all 2-D arrays of one shape.
"""

from __future__ import annotations

import numpy as np

EPS = 2.2204e-16  # MATLAB's eps, as in the benchmark's code


def _check(*maps: np.ndarray) -> list[np.ndarray]:
    maps = [np.asarray(m, dtype=np.float64) for m in maps]
    for m in maps:
        if m.ndim != 2 or m.shape != maps[0].shape:
            raise ValueError(f"saliency maps of shapes {[x.shape for x in maps]}: expected equal 2-D shapes")
        if not np.all(np.isfinite(m)):
            raise ValueError("saliency map holds NaN or infinite values")
    return maps


def kld(pred: np.ndarray, gt: np.ndarray) -> float:
    """KL divergence KL(gt || pred) of the sum-normalised maps: sum gt * log(eps + gt / (pred + eps))."""
    p, g = _check(pred, gt)
    p = p / (p.sum() + EPS)
    g = g / (g.sum() + EPS)
    return float(np.sum(g * np.log(EPS + g / (p + EPS))))


def cc(pred: np.ndarray, gt: np.ndarray) -> float:
    """Pearson's linear correlation coefficient of the two maps."""
    p, g = _check(pred, gt)
    p, g = p - p.mean(), g - g.mean()
    denom = np.sqrt((p * p).sum() * (g * g).sum())
    return float((p * g).sum() / denom) if denom > 0 else 0.0


def sim(pred: np.ndarray, gt: np.ndarray) -> float:
    """Similarity (histogram intersection): sum of min of the maps, each scaled to [0, 1] and summing to 1."""
    p, g = _check(pred, gt)
    p, g = (_unit(m) for m in (p, g))
    p, g = p / (p.sum() + EPS), g / (g.sum() + EPS)
    return float(np.minimum(p, g).sum())


def nss(pred: np.ndarray, fixations: np.ndarray) -> float:
    """Normalised scanpath saliency: mean of the standardised map (std with N-1, as MATLAB) at fixations."""
    p, f = _check(pred, fixations)
    mask = f > 0
    if not mask.any():
        raise ValueError("fixation map has no fixations")
    std = p.std(ddof=1)
    if std == 0:
        return 0.0
    return float(((p[mask] - p.mean()) / std).mean())


def scores(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """KLD, CC and SIM of a predicted map against a density map, and NSS at its fixations,
    taken as the cells at half its peak or more (the synthetic target has no fixation points)."""
    return {"KLD": kld(pred, gt), "CC": cc(pred, gt), "SIM": sim(pred, gt), "NSS": nss(pred, gt >= 0.5 * np.max(gt))}


def auc_judd(pred: np.ndarray, fixations: np.ndarray) -> float:
    """AUC-Judd: thresholds at the map's values at fixations; TPR over fixations, FPR over other pixels.

    The benchmark's optional jitter (tiny noise to break ties) is left out, so the
    score is deterministic; ties count as above threshold.
    """
    p, f = _check(pred, fixations)
    p = _unit(p)
    mask = f > 0
    n_fix, n_pix = int(mask.sum()), p.size
    if n_fix == 0:
        raise ValueError("fixation map has no fixations")
    if n_fix == n_pix:
        raise ValueError("fixation map fixates every pixel: no negatives to score against")
    thresholds = np.sort(p[mask])[::-1]
    above = np.searchsorted(np.sort(p.ravel()), thresholds, side="left")
    above = n_pix - above  # pixels with value >= threshold
    tp = np.concatenate(([0.0], np.arange(1, n_fix + 1) / n_fix, [1.0]))
    fp = np.concatenate(([0.0], (above - np.arange(1, n_fix + 1)) / (n_pix - n_fix), [1.0]))
    return float(np.trapezoid(tp, fp))


def _unit(m: np.ndarray) -> np.ndarray:
    lo, hi = m.min(), m.max()
    return (m - lo) / (hi - lo) if hi > lo else np.zeros_like(m)
