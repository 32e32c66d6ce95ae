"""One results file from several that each drove other routes of a suite.

    python -m sim_client.merge_results runs/whole*/m2da_lite_long10.json --out runs/long10/m2da_lite_long10.json

On a machine that drives a whole route in half an hour, a suite is driven a route at a time
(`sim_client.evaluate --only N`), over several sittings. The parts must hold the same agent
(the expert, or one checkpoint digest), suite, repetitions and time limit, and no route twice.
The code each part was driven with may differ: the merged file lists each part's file, routes
and code under `evaluation.parts`. Records are put in the suite's route order, re-indexed, and
scored again per repetition (`scoring.results`), so `sim_client.results_table` compares the
merged file with an expert's of the same routes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .results_table import ResultsError, agent_of, read_results
from .run import SUITES, load_suite
from .scoring import results


def repetition_blocks(path: Path, out: dict) -> list[list[dict]]:
    """The file's records split by repetition (they are stored repetition after repetition)."""
    records, count = out["_checkpoint"]["records"], out["repetitions"]["count"]
    if count < 1 or len(records) % count:
        raise ResultsError(f"{path}: {len(records)} records do not split into {count} repetitions")
    n = len(records) // count
    blocks = [records[k * n:(k + 1) * n] for k in range(count)]
    routes = [r["route_id"] for r in blocks[0]]
    for k, block in enumerate(blocks[1:], 2):
        if [r["route_id"] for r in block] != routes:
            raise ResultsError(f"{path}: repetition {k} drove {[r['route_id'] for r in block]}, "
                               f"repetition 1 {routes}")
    return blocks


def the_same(parts: list[tuple[Path, dict]], what: str, value) -> object:
    """The one value of `what` over the parts; a ResultsError names each part's when they differ."""
    values = {p: value(o) for p, o in parts}
    if len({json.dumps(v) for v in values.values()}) > 1:
        raise ResultsError(f"the parts differ in {what}: " + ", ".join(f"{p}: {v}" for p, v in values.items()))
    return next(iter(values.values()))


def merge(paths: list[Path]) -> dict:
    """The results file of every part's routes together."""
    if not paths:
        raise ResultsError("no results files to merge")
    parts = [(Path(p), read_results(p)) for p in paths]
    agent = the_same(parts, "agent", agent_of)
    setup = {key: the_same(parts, key, lambda o, key=key: (o.get("evaluation") or {}).get(key))
             for key in ("suite", "time_limit_s")}
    count = the_same(parts, "repetitions", lambda o: o["repetitions"]["count"])
    blocks = {p: repetition_blocks(p, o) for p, o in parts}
    owner: dict[str, Path] = {}
    for path, part in blocks.items():
        for r in part[0]:
            if r["route_id"] in owner:
                raise ResultsError(f"route {r['route_id']} is in both {owner[r['route_id']]} and {path}")
            owner[r["route_id"]] = path
    suite_order = [r["route_id"] for r in load_suite(setup["suite"])] if setup["suite"] in SUITES else []
    unknown = [route for route in owner if route not in suite_order]
    if setup["suite"] in SUITES and unknown:
        raise ResultsError(f"routes {unknown} ({[str(owner[r]) for r in unknown]}) are not in suite {setup['suite']}")
    order = {route: i for i, route in enumerate(suite_order or owner)}
    repetitions = []
    for k in range(count):
        records = sorted((r for part in blocks.values() for r in part[k]), key=lambda r: order[r["route_id"]])
        repetitions.append([{**r, "index": i} for i, r in enumerate(records)])
    out = results(repetitions)
    services = [s for _, o in parts for s in o.get("service") or []]
    if services:
        out["service"] = services
    out["evaluation"] = {
        **setup, "routes": [r["route_id"] for r in repetitions[0]], "repetitions": count,
        **({"checkpoint_digest": agent} if agent != "expert" else {}),
        "parts": [{"file": str(p), "routes": [r["route_id"] for r in blocks[p][0]],
                   "code": (o.get("evaluation") or {}).get("code")} for p, o in parts]}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_client.merge_results", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", type=Path, nargs="+", help="results files of the same agent, other routes each")
    parser.add_argument("--out", type=Path, required=True, help="the merged results file")
    args = parser.parse_args(argv)
    try:
        out = merge(args.results)
    except ResultsError as exc:
        print(f"merge_results: {exc}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))
    routes, scores = out["evaluation"]["routes"], out["repetitions"]["scores"]
    print(f"{args.out}: {len(routes)} routes ({', '.join(routes)}), {out['repetitions']['count']} repetition(s), "
          f"DS {scores['score_composed']['mean']:.1f} +- {scores['score_composed']['std']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
