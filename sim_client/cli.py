"""`m2da-sim`: drive benchmark routes in the simulator and score them like the CARLA leaderboard.

    m2da-sim run --suite smoke --agent expert [--repetitions N] [--out results.json] [--render DIR]
    m2da-sim run --routes my_routes.json --agent expert
    m2da-sim run --seed 42                      # a random route in the town of seed 42
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .route import RouteError
from .run import SUITES, ExpertAgent, load_suite, random_spec, run_suite, summary_table

AGENTS = {"expert": ExpertAgent}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="m2da-sim", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="drive routes and print their scores")
    which = run.add_mutually_exclusive_group(required=True)
    which.add_argument("--suite", choices=SUITES)
    which.add_argument("--routes", help="a route file (JSON, see sim_client/suites/*.json)")
    which.add_argument("--seed", type=int, help="one random 300-600 m route in the town of this seed")
    run.add_argument("--agent", choices=sorted(AGENTS), default="expert")
    run.add_argument("--repetitions", type=int, default=1)
    run.add_argument("--out", type=Path, help="write the results JSON (leaderboard layout) here")
    run.add_argument("--render", type=Path, help="write sample frames as PNG into this folder")
    run.add_argument("--only", type=int, nargs="+", help="run only these route indices")
    args = parser.parse_args(argv)
    if args.repetitions < 1:
        parser.error(f"--repetitions={args.repetitions}: expected at least 1")
    try:
        routes = [random_spec(args.seed)] if args.seed is not None else load_suite(args.suite, args.routes)
    except RouteError as exc:
        print(f"m2da-sim: {exc}", file=sys.stderr)
        return 2
    if args.only:
        bad = [i for i in args.only if not 0 <= i < len(routes)]
        if bad:
            parser.error(f"--only {bad}: the suite has routes 0..{len(routes) - 1}")
        routes = [routes[i] for i in args.only]
    out = run_suite(routes, AGENTS[args.agent], args.repetitions, args.render)
    print(summary_table(out))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=1))
        print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
