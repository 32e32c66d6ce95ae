"""Counters and latency percentiles the service reports in `info`."""

from __future__ import annotations

from collections import deque

import numpy as np


class Latencies:
    """The last `size` values (ms) of each named stage; summary() -> p50 / p90 / p99 / mean."""

    def __init__(self, size: int = 2000):
        self.size = size
        self.values: dict[str, deque] = {}

    def add(self, **stages_ms: float) -> None:
        for name, ms in stages_ms.items():
            self.values.setdefault(name, deque(maxlen=self.size)).append(float(ms))

    def summary(self) -> dict[str, dict[str, float]]:
        out = {}
        for name, values in self.values.items():
            a = np.fromiter(values, float)
            p50, p90, p99 = np.percentile(a, [50, 90, 99])
            out[name] = {"p50": p50, "p90": p90, "p99": p99, "mean": float(a.mean()), "n": len(a)}
        return out
