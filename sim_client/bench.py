"""Simulator benchmark: steps per second with all sensors at full resolution and with
privileged state only (one core), and the expert's scores on benchmark suites.

    python -m sim_client.bench [--steps 300] [--suites smoke longest36] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import cv2

from .run import ExpertAgent, load_suite, make_episode, run_suite, summary_table
from .sensors import Sensors


def steps_per_second(spec: dict, steps: int, sensors: bool) -> float:
    ep = make_episode(spec)
    agent = ExpertAgent()
    agent.reset(ep.world)
    suite = Sensors(ep.world) if sensors else None
    t0 = time.perf_counter()
    for _ in range(steps):
        if suite is not None:
            suite.read()
        ep.world.step(*agent.act(ep.world, None))
    return steps / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--suites", nargs="*", default=["smoke"])
    parser.add_argument("--out", type=Path, default=None, help="write each suite's results JSON here")
    args = parser.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    cv2.setNumThreads(1)  # one core, as the target says
    for spec in (load_suite("long10")[0], load_suite("longest36")[0]):  # normal and dense traffic
        print(f"route {spec['route_id']} ({spec['density']} traffic, {spec['weather']} {spec['daylight']}), "
              f"{args.steps} steps:")
        print(f"  all sensors (3 x 800x600 cameras + 32-channel LiDAR): "
              f"{steps_per_second(spec, args.steps, True):.1f} steps/s (target >= 20)")
        print(f"  privileged only: {steps_per_second(spec, args.steps, False):.1f} steps/s (target >= 200)")
    for suite in args.suites:
        t0 = time.perf_counter()
        out = run_suite(load_suite(suite), ExpertAgent, progress=True)
        print(f"expert on {suite} ({time.perf_counter() - t0:.0f} s):\n{summary_table(out)}")
        if args.out:
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / f"expert_{suite}.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
