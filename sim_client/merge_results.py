"""One results file from several that each drove other routes of a suite.

    python -m sim_client.merge_results runs/whole*/m2da_lite_long10.json --out runs/long10/m2da_lite_long10.json

On a machine that drives a whole route in half an hour, a suite is driven a route at a time
(`sim_client.evaluate --only N`), and a repetition at a time (`--repetition K`), over several
sittings. The parts must hold the same agent (the expert, or one checkpoint digest), suite and
time limit, no route in the same repetition twice, and every repetition the same routes. A
record's repetition is the one it says (`repetition`, the 0-based index `run_suite` keeps),
else its place in its file (older files). The code each part was driven with may differ: the
merged file lists each part's file, routes, repetitions and code under `evaluation.parts`.
With `--replace` a route of a repetition that several parts hold is taken from the last of
them on the command line (a route driven again since the merged file it is in).
Records are put in repetition and then the suite's route order, re-indexed, and scored again
per repetition (`scoring.results`), so `sim_client.results_table` compares the merged file
with an expert's of the same routes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .results_table import ResultsError, agent_of, read_results
from .route import RouteError
from .run import suite_routes
from .scoring import results


def repetition_blocks(path: Path, out: dict) -> dict[int, list[dict]]:
    """The file's records by the 0-based index of their repetition (they are stored repetition
    after repetition; a record without 'repetition' is of its block's place in the file)."""
    records, count = out["_checkpoint"]["records"], out["repetitions"]["count"]
    if count < 1 or len(records) % count:
        raise ResultsError(f"{path}: {len(records)} records do not split into {count} repetitions")
    n = len(records) // count
    blocks: dict[int, list[dict]] = {}
    for k in range(count):
        block = records[k * n:(k + 1) * n]
        reps = {r.get("repetition", k) for r in block}
        if len(reps) > 1:
            raise ResultsError(f"{path}: the records of block {k + 1} say repetitions {sorted(reps)}")
        rep = reps.pop()
        if rep in blocks:
            raise ResultsError(f"{path}: repetition {rep + 1} is in it twice")
        blocks[rep] = block
    routes = [r["route_id"] for r in next(iter(blocks.values()))]
    for rep, block in blocks.items():
        if [r["route_id"] for r in block] != routes:
            raise ResultsError(f"{path}: repetition {rep + 1} drove {[r['route_id'] for r in block]}, "
                               f"another {routes}")
    return blocks


def the_same(parts: list[tuple[Path, dict]], what: str, value) -> object:
    """The one value of `what` over the parts; a ResultsError names each part's when they differ."""
    values = {p: value(o) for p, o in parts}
    if len({json.dumps(v) for v in values.values()}) > 1:
        raise ResultsError(f"the parts differ in {what}: " + ", ".join(f"{p}: {v}" for p, v in values.items()))
    return next(iter(values.values()))


def merge(paths: list[Path], replace: bool = False) -> dict:
    """The results file of every part's routes together. replace: a route of a repetition in
    several parts is the last part's (else that is an error)."""
    if not paths:
        raise ResultsError("no results files to merge")
    parts = [(Path(p), read_results(p)) for p in paths]
    agent = the_same(parts, "agent", agent_of)
    setup = {key: the_same(parts, key, lambda o, key=key: (o.get("evaluation") or {}).get(key))
             for key in ("suite", "time_limit_s")}
    blocks = {p: repetition_blocks(p, o) for p, o in parts}
    owner: dict[tuple[str, int], Path] = {}
    for path, part in blocks.items():
        for rep, block in part.items():
            for r in block:
                if (r["route_id"], rep) in owner and not replace:
                    raise ResultsError(f"route {r['route_id']} of repetition {rep + 1} is in both "
                                       f"{owner[r['route_id'], rep]} and {path} (--replace: take the last)")
                owner[r["route_id"], rep] = path
    blocks = {p: {rep: [r for r in block if owner[r["route_id"], rep] == p] for rep, block in part.items()}
              for p, part in blocks.items()}
    blocks = {p: {rep: block for rep, block in part.items() if block} for p, part in blocks.items()}
    try:
        suite_order = [r["route_id"] for r in suite_routes(setup["suite"])[1]] if setup["suite"] else []
    except RouteError:
        suite_order = []  # a route file no longer where it was driven from: the parts' order
    unknown = sorted({route for route, _ in owner if route not in suite_order})
    if suite_order and unknown:
        where = sorted({str(path) for (route, _), path in owner.items() if route in unknown})
        raise ResultsError(f"routes {unknown} ({where}) are not in suite {setup['suite']}")
    order = {route: i for i, route in enumerate(suite_order or dict.fromkeys(route for route, _ in owner))}
    driven = sorted({rep for _, rep in owner})
    routes = {rep: sorted((route for route, k in owner if k == rep), key=order.get) for rep in driven}
    for rep in driven[1:]:
        if routes[rep] != routes[driven[0]]:
            raise ResultsError(f"the parts differ in repetitions: repetition {rep + 1} has routes {routes[rep]}, "
                               f"repetition {driven[0] + 1} {routes[driven[0]]}")
    repetitions = []
    for rep in driven:
        records = sorted((r for part in blocks.values() for r in part.get(rep, [])), key=lambda r: order[r["route_id"]])
        repetitions.append([{**r, "index": i, "repetition": rep} for i, r in enumerate(records)])
    out = results(repetitions)
    services = [s for _, o in parts for s in o.get("service") or []]
    if services:
        out["service"] = services
    out["evaluation"] = {
        **setup, "routes": [r["route_id"] for r in repetitions[0]], "repetitions": len(driven),
        "repetition_numbers": [rep + 1 for rep in driven],
        **({"checkpoint_digest": agent} if agent != "expert" else {}),
        "parts": [{"file": str(p), "routes": [r["route_id"] for r in next(iter(blocks[p].values()), [])],
                   "repetitions": [rep + 1 for rep in sorted(blocks[p])],
                   "code": (o.get("evaluation") or {}).get("code")} for p, o in parts]}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_client.merge_results", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", type=Path, nargs="+", help="results files of the same agent, other routes each")
    parser.add_argument("--out", type=Path, required=True, help="the merged results file")
    parser.add_argument("--replace", action="store_true",
                        help="a route in several parts is the last one's (one driven again since)")
    args = parser.parse_args(argv)
    try:
        out = merge(args.results, args.replace)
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
