"""Markdown tables of closed-loop results: each results file a row, the expert's beside them.

    python -m sim_client.results_table runs/eval/expert_long10.json runs/eval/m2da_long10.json \\
        runs/eval/ablation_*.json --out docs/eval/long10.md

A row names its agent from the file: the expert, or the service's model (its preset, the views
it takes in and whether LVAFusion and the DA predictor are on), so the ablation rows of the
paper's input and module studies label themselves. DS, RC and IS are the mean +- std over
repetitions; "of expert" is the row's mean DS over the expert's; infractions are per km driven.
Every file must hold the same routes as the expert's, or the comparison means nothing. Routes
whose agent could not go on (records with a `failure`, as in the global record's
`meta.exceptions`: its service stopped answering) are named under the table: their scores count only what was driven.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .scoring import crashed

INFRACTION_COLUMNS = {  # column -> the leaderboard's infraction keys it sums
    "collisions/km": ("collisions_pedestrian", "collisions_vehicle", "collisions_layout"),
    "red lights/km": ("red_light",),
    "stop signs/km": ("stop_infraction",),
    "off route/km": ("outside_route_lanes", "route_dev"),
    "blocked or timeout/km": ("vehicle_blocked", "route_timeout"),
}


class ResultsError(ValueError):
    """A results file is unreadable or does not compare; the message names it."""


def read_results(path: Path) -> dict:
    try:
        out = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ResultsError(f"{path}: unreadable ({exc})") from exc
    if not isinstance(out, dict) or not all(isinstance(out.get(k), dict) for k in ("_checkpoint", "repetitions")) \
            or "global_record" not in out["_checkpoint"] or "scores" not in out["repetitions"]:
        raise ResultsError(f"{path}: not an m2da-sim results file (no _checkpoint.global_record / repetitions)")
    return out


def agent_label(out: dict) -> str:
    """'expert', or the model: preset, views (DA = DA-weighted front), LVAFusion on/off, and
    'pre-norm' where its transformer is (`TransformerConfig.norm_first`)."""
    service = out.get("service") or []
    if not service:
        return "expert"
    model = service[0].get("model", {})
    fusion = model.get("fusion", {})
    views = fusion.get("views", [])
    names = {"left": "L", "front": "F", "right": "R", "front_da": "DA", "lidar": "LiDAR"}
    inputs = "+".join(names.get(v, v) for v in views)
    lva = "LVAFusion" if fusion.get("lvafusion") else "concat"
    norm = ", pre-norm" if model.get("transformer", {}).get("norm_first") else ""
    return f"{model.get('name', '?')}: {inputs}, {lva}{norm}"


def agent_of(out: dict) -> str:
    """'expert', or the served checkpoint's digest ('?' where the file does not give it)."""
    service = out.get("service") or []
    return service[0].get("checkpoint", {}).get("digest", "?") if service else "expert"


def route_ids(out: dict) -> list[str]:
    return sorted({r["route_id"] for r in out["_checkpoint"]["records"]})


def row(out: dict, expert_ds: float | None) -> dict[str, str]:
    rep, g = out["repetitions"], out["_checkpoint"]["global_record"]
    s = rep["scores"]
    cells = {
        "agent": agent_label(out),
        "checkpoint": "-" if agent_of(out) == "expert" else agent_of(out)[:8],
        "reps": str(rep["count"]),
        "DS": f"{s['score_composed']['mean']:.1f} ± {s['score_composed']['std']:.1f}",
        "RC": f"{s['score_route']['mean']:.1f} ± {s['score_route']['std']:.1f}",
        "IS": f"{s['score_penalty']['mean']:.3f} ± {s['score_penalty']['std']:.3f}",
        "of expert": f"{100 * s['score_composed']['mean'] / expert_ds:.0f}%" if expert_ds else "-",
        "km": f"{g['meta']['km_driven']:.2f}",
    }
    for column, keys in INFRACTION_COLUMNS.items():
        cells[column] = f"{sum(g['infractions'].get(k, 0.0) for k in keys):.2f}"
    return cells


def table(paths: list[Path]) -> str:
    """One markdown table; the first file that has no service is the expert reference."""
    results = [(p, read_results(p)) for p in paths]
    experts = [(p, o) for p, o in results if not o.get("service")]
    if not experts:
        raise ResultsError(f"none of {[str(p) for p in paths]} is an expert run (m2da-sim run --agent expert)")
    expert_path, expert = experts[0]
    routes = route_ids(expert)
    for path, out in results:
        if route_ids(out) != routes:
            raise ResultsError(f"{path}: routes {route_ids(out)} differ from the expert's ({expert_path}: {routes})")
    expert_ds = expert["repetitions"]["scores"]["score_composed"]["mean"]
    rows = [row(out, expert_ds) for _, out in results]
    header = list(rows[0])
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r[h] for h in header) + " |" for r in rows]
    notes = []
    for r, (_, out) in zip(rows, results):
        failed = [f"{r['route_id']} ended '{r['status']}'" for r in crashed(out["_checkpoint"]["records"])]
        if failed:
            notes.append(f"{r['agent']} ({r['checkpoint']}): {', '.join(failed)}, scored on what was driven")
    return "\n".join(lines + ([""] + notes if notes else []))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_client.results_table", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", type=Path, nargs="+", help="m2da-sim run --out files (one an expert run)")
    parser.add_argument("--out", type=Path, help="write the table here as well as printing it")
    args = parser.parse_args(argv)
    try:
        text = table(args.results)
    except ResultsError as exc:
        print(f"results_table: {exc}", file=sys.stderr)
        return 2
    publish(text, args.out)
    return 0


def publish(text: str, path: Path | None) -> None:
    """Print the table, and write it to `path` when given."""
    print(text)
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text + "\n")


if __name__ == "__main__":
    sys.exit(main())
