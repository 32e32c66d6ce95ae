"""Closed-loop evaluation of checkpoints beside the expert, and the table of the results.

    python -m sim_client.evaluate checkpoints/m2da_lite.safetensors runs/ablation/*.safetensors \\
        --suite long10 --repetitions 3 --out-dir runs/eval --table docs/eval/long10.md

The expert drives the suite first (`expert_<suite>.json`); then each checkpoint is served by
its own `m2da-service` on loopback and drives the same routes with the same repetitions
(`<checkpoint name>_<suite>.json`). The table (`sim_client.results_table`) labels each row by
its model's inputs and fusion, so the same command makes the paper's ablation tables from
checkpoints trained with other `fusion.views` / `fusion.lvafusion`. A results file already in
--out-dir is reused when it was made with the same suite, routes, repetitions, time limit and
source (`code_version`, from the git trees of the four packages: a controller or simulator
change drives other results from the same weights), and for a checkpoint the same file
digest, so a stopped evaluation goes on where it stopped. --time-limit cuts every route, the
expert's too, after that many seconds of driving (for machines too slow to drive whole
routes); the table then compares the first seconds of each route.

--by-route drives each route as its own part, in --out-dir/<route id>/, and merges the parts
into the files of the suite (`sim_client.merge_results`): a whole `long10` takes hours on a
laptop CPU, and a stopped evaluation then goes on from the route it stopped in, with every
route done before reused.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
from pathlib import Path

from .cli import service_metadata
from .local_service import ServiceExited, local_service
from .merge_results import merge
from .results_table import ResultsError, publish, table
from .run import SUITES, ExpertAgent, Recording, load_suite, run_suite, summary_table
from .service_agent import ServiceAgent

SOURCE = ("m2da", "sim_client", "service", "client")  # the packages whose code a drive runs


def evaluate(checkpoints: list[str], suite: str, repetitions: int, out_dir: Path, time_limit_s: float | None,
             only: list[int] | None = None, deadline_s: float = 2.0, record: bool = False,
             by_route: bool = False) -> list[Path]:
    """The results files: the expert's first, then one per checkpoint. record: each checkpoint's
    drives are also written as MCAP beside its results file: <checkpoint name>_<suite>.mcap for
    one drive, <checkpoint name>_<suite>_<route>_r<rep>.mcap for several (`run.Recording`).
    by_route: each route is driven into out_dir/<route id>/ and the parts merged."""
    routes = load_suite(suite)
    indices = list(range(len(routes))) if only is None else list(only)
    bad = [i for i in indices if not 0 <= i < len(routes)]
    if bad:
        raise ResultsError(f"route indices {bad} are not in suite {suite} (0-{len(routes) - 1})")
    if by_route:
        parts = [evaluate(checkpoints, suite, repetitions, out_dir / routes[i]["route_id"], time_limit_s, [i],
                          deadline_s, record) for i in indices]
        return [merged(out_dir / agent[0].name, agent) for agent in zip(*parts)]
    routes = [routes[i] for i in indices]
    out_dir.mkdir(parents=True, exist_ok=True)
    setup = {"suite": suite, "routes": [r["route_id"] for r in routes], "repetitions": repetitions,
             "time_limit_s": time_limit_s, "code": code_version()}
    paths = [out_dir / f"expert_{suite}.json"]
    if not done(paths[0], setup):
        write(paths[0], run_suite(routes, ExpertAgent, repetitions, time_limit_s=time_limit_s), setup)
    for ckpt in checkpoints:
        path = out_dir / f"{Path(ckpt).stem}_{suite}.json"
        with open(ckpt, "rb") as f:  # sha256, as the service reports it; other weights at that path: run again
            of_this = {**setup, "checkpoint_digest": hashlib.file_digest(f, "sha256").hexdigest()}
        if not done(path, of_this):
            with local_service(ckpt) as (client, info):
                if not info["checkpoint"].get("trained"):
                    print(f"evaluate: {ckpt} is UNTRAINED (random weights)", flush=True)
                recording = (Recording(path.with_suffix(".mcap"), metadata={"suite": suite, **service_metadata(info)})
                             if record else None)
                out = run_suite(routes, lambda: ServiceAgent(client, deadline_s), repetitions,
                                time_limit_s=time_limit_s, recording=recording)
                out["service"] = [info]
            write(path, out, of_this)
        paths.append(path)
    return paths


def merged(path: Path, parts: list[Path]) -> Path:
    """`path`, written with the results of the parts (one agent, other routes each) merged."""
    out = merge(parts)
    print(summary_table(out), flush=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    return path


def code_version() -> str:
    """The source that drives: a digest of the packages' git trees at HEAD (so a commit of docs
    alone keeps it) plus one of their uncommitted changes and new files; 'unknown' outside a
    git checkout (results are then reused on the rest of the setup)."""
    root = Path(__file__).resolve().parents[1]
    git = ["git", "-C", str(root)]
    try:
        trees = subprocess.run([*git, "rev-parse", *(f"HEAD:{p}" for p in SOURCE)], capture_output=True,
                               check=True).stdout
        changes = subprocess.run([*git, "diff", "HEAD", "--", *SOURCE], capture_output=True, check=True).stdout
        new = subprocess.run([*git, "ls-files", "--others", "--exclude-standard", "-z", "--", *SOURCE],
                             capture_output=True, check=True).stdout.split(b"\0")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    for name in filter(None, new):
        changes += name + b"\0" + (root / name.decode()).read_bytes()
    version = hashlib.sha256(trees).hexdigest()[:16]
    return f"{version}+{hashlib.sha256(changes).hexdigest()[:12]}" if changes else version


def done(path: Path, setup: dict) -> bool:
    """Whether `path` holds results of this very setup (a file of another is run again)."""
    try:
        return json.loads(path.read_text()).get("evaluation") == setup
    except (OSError, json.JSONDecodeError, AttributeError):
        return False


def write(path: Path, out: dict, setup: dict) -> None:
    print(summary_table(out), flush=True)
    out["evaluation"] = setup
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=1))
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_client.evaluate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoints", nargs="+", help="checkpoints to evaluate, each in its own service")
    parser.add_argument("--suite", choices=SUITES, default="long10")
    parser.add_argument("--repetitions", type=int, default=3)
    parser.add_argument("--only", type=int, nargs="+", help="only these route indices")
    parser.add_argument("--time-limit", type=float, metavar="SECONDS", help="cut every route after this long")
    parser.add_argument("--deadline-ms", type=float, default=2000.0,
                        help="no control within this long counts as a brake (lockstep)")
    parser.add_argument("--out-dir", type=Path, default=Path("runs/eval"))
    parser.add_argument("--table", type=Path, help="write the markdown table here too")
    parser.add_argument("--record", action="store_true",
                        help="record each checkpoint's drives as MCAP beside its results file")
    parser.add_argument("--by-route", action="store_true",
                        help="drive each route into OUT_DIR/<route id>/ and merge: resumable route by route")
    args = parser.parse_args(argv)
    missing = [c for c in args.checkpoints if not Path(c).is_file()]
    if missing or args.repetitions < 1:
        parser.error(f"checkpoints {missing} do not exist" if missing else f"--repetitions {args.repetitions} < 1")
    try:
        paths = evaluate(args.checkpoints, args.suite, args.repetitions, args.out_dir, args.time_limit, args.only,
                         args.deadline_ms / 1e3, args.record, args.by_route)
        text = table(paths)
    except (ServiceExited, ResultsError) as exc:
        print(f"evaluate: {exc}", file=sys.stderr)
        return 1
    if args.time_limit:
        text += f"\n\nEvery route cut after {args.time_limit:g} s of driving, the expert's too."
    publish(text, args.table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
