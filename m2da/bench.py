"""Benchmark: parameters, forward latency (batch 1) per preset and precision, preprocessing cost.

    python -m m2da.bench [--presets tiny lite paper] [--threads 2] [--iters 30]

Latency is the median over `--iters` timed forwards after warm-up. bf16 accuracy is
reported against fp32 on the same weights and inputs: the largest waypoint difference (m),
the largest object-probability difference, and the CC of the two attention maps. Weights
are random; batch-norm statistics are calibrated on random inputs first, so the maps are
not flat. A torchvision ResNet50 (224, bf16, channels-last) is timed beside each preset,
since shared CPUs vary: the project's targets were set where it took 20.5 ms, and
`bf16_ms_at_ref_20.5` scales the preset's time to that speed.
"""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np
import torch
from tqdm import tqdm

from . import saliency
from .config import PRESETS, preset
from .model import build, for_inference
from .preprocess import camera_views, lidar_bev


def median_ms(fn, iters: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def bench_model(name: str, iters: int, reference) -> dict:
    """One preset's row. `reference()` times the ResNet50 reference; it runs right before and
    after the bf16 timing, since a shared CPU's speed drifts, and scales bf16 to 20.5 ms."""
    torch.manual_seed(0)
    model = build(preset(name))
    inputs = model.example_inputs(1)
    with torch.no_grad():  # calibrate batch-norm statistics
        for seed in range(4):
            model.train()(model.example_inputs(2, seed=seed + 1))
    model.eval()
    row = {"preset": name, "params_M": sum(p.numel() for p in model.parameters()) / 1e6,
           "tokens": model.token_count()}
    outputs = {}
    for precision in ("fp32", "bf16"):
        fast = for_inference(copy.deepcopy(model), precision)
        with torch.no_grad():
            outputs[precision] = fast(inputs)
            before = reference() if precision == "bf16" else None
            row[f"{precision}_ms"] = median_ms(lambda fast=fast: fast(inputs), iters)
    row["ref_resnet50_ms"] = (before + reference()) / 2
    row["bf16_ms_at_ref_20.5"] = row["bf16_ms"] * 20.5 / row["ref_resnet50_ms"]
    ref, low = outputs["fp32"], outputs["bf16"]
    row["bf16_max_wp_err_m"] = float((low["waypoints"] - ref["waypoints"]).abs().max())
    row["bf16_max_obj_prob_err"] = float((low["objects"][..., 0].sigmoid() - ref["objects"][..., 0].sigmoid())
                                         .abs().max())
    if "attention" in ref:
        row["bf16_attention_cc"] = saliency.cc(low["attention"][0, 0].exp().numpy(),
                                               ref["attention"][0, 0].exp().numpy())
    return row


def bench_preprocess(iters: int) -> dict:
    rng = np.random.default_rng(0)
    cfg = preset("paper")
    frames = [rng.integers(0, 255, (600, 800, 3), dtype=np.uint8) for _ in range(3)]
    points = np.column_stack([rng.uniform(-40, 40, (100_000, 2)), rng.uniform(-1, 3, (100_000, 1)),
                              rng.uniform(0, 1, (100_000, 1))]).astype(np.float32)
    return {"cameras_3x800x600_ms": median_ms(lambda: camera_views(*frames, cfg.camera), iters),
            "lidar_bev_100k_points_ms": median_ms(lambda: lidar_bev(points, cfg.lidar), iters)}


def reference_resnet50_ms(iters: int) -> float:
    from torchvision.models import resnet50
    net = resnet50(weights=None).eval().to(torch.bfloat16, memory_format=torch.channels_last)
    x = torch.randn(1, 3, 224, 224).to(torch.bfloat16, memory_format=torch.channels_last)
    with torch.no_grad():
        return median_ms(lambda: net(x), iters)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=list(PRESETS), choices=PRESETS)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--iters", type=int, default=30)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} threads, batch 1, median of {args.iters}")
    pre = bench_preprocess(args.iters)
    print("preprocess: " + ", ".join(f"{k} {v:.2f}" for k, v in pre.items()))
    rows = [bench_model(name, args.iters, lambda: reference_resnet50_ms(args.iters))
            for name in tqdm(args.presets, desc="presets")]
    header = ("preset", "params_M", "tokens", "fp32_ms", "bf16_ms", "ref_resnet50_ms", "bf16_ms_at_ref_20.5",
              "bf16_max_wp_err_m", "bf16_max_obj_prob_err", "bf16_attention_cc")
    print("\n" + " | ".join(f"{h:>12}" for h in header))
    for row in rows:
        print(" | ".join(f"{row[h]:>12.3f}" if isinstance(row.get(h), float) else f"{row.get(h, '-')!s:>12}"
                         for h in header))


if __name__ == "__main__":
    main()
