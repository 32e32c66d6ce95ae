"""Closed-loop evaluation of checkpoints beside the expert, and the table of the results.

    python -m sim_client.evaluate checkpoints/m2da_lite.safetensors runs/ablation/*.safetensors \\
        --suite long10 --repetitions 3 --out-dir runs/eval --table docs/eval/long10.md
    python -m sim_client.evaluate checkpoints/m2da_lite.safetensors --suite docs/eval/junction30_routes.json \\
        --repetitions 1 --record      # a route file of your own: its files are named by its stem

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

--repetition K drives the K-th repetition alone (its traffic; files `..._r<K>.json`), so that
the repetitions of a suite, too, can be driven one sitting at a time and joined by
`sim_client.merge_results`. --by-route drives each route as its own part, in
--out-dir/<route id>/, and merges the parts into the files of the suite
(`sim_client.merge_results`): a whole `long10` takes hours on a laptop CPU, and a stopped
evaluation then goes on from the route it stopped in, with every route done before reused.
--workers N drives N routes at once, each as its own vehicle
through one shared service, which batches their frames (for a GPU, or a CPU with cores to
spare: the simulator takes one core a route). --connect drives through a service that is
already running, e.g. on a GPU host:

    m2da-service --checkpoint checkpoints/m2da_lite.safetensors --listen tcp/0.0.0.0:7447   # GPU host
    python -m sim_client.evaluate checkpoints/m2da_lite.safetensors --suite longest36 --by-route \\
        --workers 12 --connect tcp/GPU-HOST:7447
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import time
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from client.session import ConfigError, zenoh_config

from .cli import service_metadata
from .local_service import ServiceExited, checkpoint_digest, free_port, local_service, running_service
from .merge_results import merge
from .results_table import ResultsError, publish, table
from .route import RouteError
from .run import SUITES, ExpertAgent, Recording, failed_routes, run_suite, suite_routes, summary_table
from .service_agent import ANSWER_TIMEOUT_S, ServiceAgent

SOURCE = ("m2da", "sim_client", "service", "client")  # the packages whose code a drive runs
PRECISIONS = ("auto", "fp32", "bf16")  # m2da-service --precision (sim_client does not import service)


class PartsFailed(RuntimeError):
    """Route parts driven by child processes failed (`drive_parts`)."""


@dataclass(frozen=True)
class Serving:
    """How checkpoints are served. connect: the endpoint of a service already running (one
    checkpoint; e.g. on a GPU host), instead of one started on loopback for each checkpoint
    on `device`; vehicle: the id this process drives as; workers: route parts driven at once
    (with by_route), each by a child process as its own vehicle. precision: the services'
    (`m2da-service --precision`); other than 'auto', it is part of the results' setup, and a
    service at `connect` must run it: fp32 and bf16 round differently, and drives part."""

    connect: str | None = None
    vehicle: str = "ego"
    workers: int = 1
    device: str = "cpu"
    precision: str = "auto"

    def service_args(self) -> tuple[str, ...]:
        return ("--device", self.device, "--precision", self.precision)

    def setup(self) -> dict:
        """What of the serving makes other results: the precision, where one is asked for."""
        return {} if self.precision == "auto" else {"precision": self.precision}

    def service(self, checkpoint: str):
        """A context manager yielding (client, info) of the service that serves `checkpoint`."""
        if self.connect:
            return running_service(self.connect, checkpoint, self.vehicle, precision=self.precision)
        return local_service(checkpoint, extra_args=self.service_args(), vehicle=self.vehicle)


def evaluate(checkpoints: list[str], suite: str, repetitions: int, out_dir: Path, time_limit_s: float | None,
             only: list[int] | None = None, answer_timeout_s: float = ANSWER_TIMEOUT_S, record: bool = False,
             by_route: bool = False, serving: Serving = Serving(), repetition: int | None = None) -> list[Path]:
    """The results files: the expert's first, then one per checkpoint. record: each checkpoint's
    drives are also written as MCAP beside its results file: <checkpoint name>_<suite>.mcap for
    one drive, <checkpoint name>_<suite>_<route>_r<rep>.mcap for several (`run.Recording`).
    by_route: each route is driven into out_dir/<route id>/ and the parts merged, with
    serving.workers > 1 that many at once (`drive_parts`). repetition: instead of `repetitions`,
    drive that one alone (1-based: the traffic the K-th repetition of any run has), into files
    named <agent>_<suite>_r<K>.json, which `merge_results` joins with the other repetitions."""
    try:
        name, routes = suite_routes(suite)
    except RouteError as exc:
        raise ResultsError(str(exc)) from exc
    indices = list(range(len(routes))) if only is None else list(only)
    bad = [i for i in indices if not 0 <= i < len(routes)]
    if bad:
        raise ResultsError(f"route indices {bad} are not in suite {suite} (0-{len(routes) - 1})")
    if serving.connect is not None and len(checkpoints) != 1:
        raise ResultsError(f"a service at {serving.connect} serves one checkpoint; got {len(checkpoints)}")
    if repetition is not None and repetition < 1:
        raise ResultsError(f"repetition {repetition}: expected a repetition number >= 1")
    if by_route:
        if serving.workers > 1:
            drive_parts(checkpoints, suite, repetitions, out_dir, time_limit_s, indices, answer_timeout_s, record,
                        serving, repetition)
        parts = [evaluate(checkpoints, suite, repetitions, out_dir / routes[i]["route_id"], time_limit_s, [i],
                          answer_timeout_s, record, serving=serving, repetition=repetition) for i in indices]
        return [merged(out_dir / agent[0].name, agent) for agent in zip(*parts)]
    routes = [routes[i] for i in indices]
    out_dir.mkdir(parents=True, exist_ok=True)
    setup = {"suite": suite, "routes": [r["route_id"] for r in routes], "repetitions": repetitions,
             "time_limit_s": time_limit_s, "code": code_version()}
    driven: int | list[int] = repetitions
    suffix = ""
    if repetition is not None:  # that one alone: the results say so, and are not those of all `repetitions`
        setup = {**setup, "repetitions": 1, "repetition": repetition}
        driven, suffix = [repetition - 1], f"_r{repetition}"
    paths = [out_dir / f"expert_{name}{suffix}.json"]
    if not done(paths[0], setup):
        write(paths[0], run_suite(routes, ExpertAgent, driven, time_limit_s=time_limit_s), setup)
    for ckpt in checkpoints:
        path = out_dir / f"{Path(ckpt).stem}_{name}{suffix}.json"
        of_this = {**setup, "checkpoint_digest": checkpoint_digest(ckpt),  # other weights at that path: run again
                   **serving.setup()}
        if not done(path, of_this):
            with serving.service(ckpt) as (client, info):
                if not info["checkpoint"].get("trained"):
                    print(f"evaluate: {ckpt} is UNTRAINED (random weights)", flush=True)
                recording = (Recording(path.with_suffix(".mcap"), metadata={"suite": suite, **service_metadata(info)})
                             if record else None)
                out = run_suite(routes, lambda: ServiceAgent(client, answer_timeout_s), driven,
                                time_limit_s=time_limit_s, recording=recording)
                out["service"] = [info]
            write(path, out, of_this)
        paths.append(path)
    return paths


def drive_parts(checkpoints: list[str], suite: str, repetitions: int, out_dir: Path, time_limit_s: float | None,
                indices: list[int], answer_timeout_s: float, record: bool, serving: Serving,
                repetition: int | None = None) -> None:
    """Drive the route parts `indices` of each checkpoint `serving.workers` at a time, each part
    in a child `evaluate` of its own (the expert's drive of that route first) as vehicle
    ego<index>, all sharing one service: the one at `serving.connect`, or one started here on
    loopback. The service batches the vehicles' frames, so on a GPU N parts take little
    longer than one; batched forwards may differ from single ones in the last bits, so a
    route's drive need not repeat exactly. A part already done returns at once; each
    child's output is <part>/<checkpoint name>.log. PartsFailed names the parts that failed."""
    routes = suite_routes(suite)[1]
    for ckpt in checkpoints:
        port = None if serving.connect else free_port()
        endpoint = serving.connect or f"tcp/127.0.0.1:{port}"
        with nullcontext() if serving.connect else local_service(ckpt, extra_args=serving.service_args(), port=port):
            jobs = []
            for i in indices:
                part = out_dir / routes[i]["route_id"]
                cmd = [sys.executable, "-m", "sim_client.evaluate", ckpt, "--suite", suite, "--repetitions",
                       str(repetitions), "--only", str(i), "--out-dir", str(part), "--answer-timeout",
                       str(answer_timeout_s), "--connect", endpoint, "--vehicle", f"ego{i}",
                       *(["--time-limit", str(time_limit_s)] if time_limit_s is not None else []),
                       *(["--repetition", str(repetition)] if repetition is not None else []),
                       "--precision", serving.precision,
                       *(["--record"] if record else [])]
                jobs.append((cmd, part / f"{Path(ckpt).stem}.log"))
            failed = run_children(jobs, serving.workers, f"{Path(ckpt).stem} on {suite}")
        if failed:
            raise PartsFailed(f"{len(failed)} of {len(jobs)} parts failed: " + "; ".join(failed))


def run_children(jobs: list[tuple[list[str], Path]], workers: int, desc: str) -> list[str]:
    """Run the commands `workers` at a time, each writing its output to its log; the ones
    that failed, with exit code and log. Those still running are stopped if this is."""
    pending, running, failed = list(jobs), {}, []
    with tqdm(total=len(jobs), desc=desc, unit="part") as bar:
        try:
            while pending or running:
                while pending and len(running) < workers:
                    cmd, log = pending.pop(0)
                    log.parent.mkdir(parents=True, exist_ok=True)
                    with open(log, "w") as out:
                        running[subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)] = log
                for proc in [p for p in running if p.poll() is not None]:
                    log = running.pop(proc)
                    if proc.returncode:
                        failed.append(f"{log.parent.name} (exit code {proc.returncode}, see {log})")
                    bar.update()
                time.sleep(0.2)
        finally:
            for proc in running:
                proc.terminate()
            for proc in running:
                proc.wait(30)
    return failed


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
    """Whether `path` holds results of this very setup in which every route's agent went on to
    the route's end (a file of another setup, or with a route whose service was lost, is run
    again)."""
    try:
        out = json.loads(path.read_text())
        return out.get("evaluation") == setup and not failed_routes(out)
    except (OSError, json.JSONDecodeError, AttributeError, KeyError, TypeError):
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
    parser.add_argument("--suite", default="long10",
                        help=f"one of {', '.join(SUITES)}, or a route file (JSON, see sim_client/suites/)")
    parser.add_argument("--repetitions", type=int, default=3)
    parser.add_argument("--repetition", type=int, metavar="K",
                        help="instead of --repetitions, drive repetition K alone (1-based: the K-th one's "
                             "traffic), into <agent>_<suite>_rK.json, for merge_results")
    parser.add_argument("--only", type=int, nargs="+", help="only these route indices")
    parser.add_argument("--time-limit", type=float, metavar="SECONDS", help="cut every route after this long")
    parser.add_argument("--answer-timeout", type=float, default=ANSWER_TIMEOUT_S, metavar="SECONDS",
                        help="a service silent this long for a frame ends the route as 'Failed - Agent crashed' "
                             "(the simulator waits for every answer: lockstep)")
    parser.add_argument("--out-dir", type=Path, default=Path("runs/eval"))
    parser.add_argument("--table", type=Path, help="write the markdown table here too")
    parser.add_argument("--record", action="store_true",
                        help="record each checkpoint's drives as MCAP beside its results file")
    parser.add_argument("--by-route", action="store_true",
                        help="drive each route into OUT_DIR/<route id>/ and merge: resumable route by route")
    parser.add_argument("--workers", type=int, default=1,
                        help="with --by-route: drive this many routes at once, sharing one service")
    parser.add_argument("--connect", metavar="ENDPOINT",
                        help="drive through the service running there (e.g. tcp/10.0.0.7:7447; one checkpoint, "
                             "its weights) instead of starting one on loopback")
    parser.add_argument("--vehicle", default="ego", help="the vehicle id to drive as")
    parser.add_argument("--device", default="cpu", help="where the services started here run the model (cuda, ...)")
    parser.add_argument("--precision", choices=PRECISIONS, default="auto",
                        help="the services' precision (auto: bf16 where the CPU runs it natively); with --connect, "
                             "the one the service there must run. Results of one CPU compare with another's only "
                             "in the same precision")
    args = parser.parse_args(argv)
    missing = [c for c in args.checkpoints if not Path(c).is_file()]
    if missing:
        parser.error(f"checkpoints {missing} do not exist")
    if args.repetitions < 1:
        parser.error(f"--repetitions {args.repetitions}: expected >= 1")
    if args.repetition is not None and args.repetition < 1:
        parser.error(f"--repetition {args.repetition}: expected a repetition number >= 1")
    for flag, seconds in (("--time-limit", args.time_limit), ("--answer-timeout", args.answer_timeout)):
        if seconds is not None and not seconds > 0:  # said now, not after the expert has driven
            parser.error(f"{flag} {seconds}: expected > 0 seconds")
    if args.workers < 1 or (args.workers > 1 and not args.by_route):
        parser.error(f"--workers {args.workers}: expected >= 1, and more than 1 only with --by-route")
    if args.connect is not None:
        try:
            zenoh_config(connect=[args.connect])
        except ConfigError as exc:
            parser.error(f"--connect: {exc}")
    try:
        paths = evaluate(args.checkpoints, args.suite, args.repetitions, args.out_dir, args.time_limit, args.only,
                         args.answer_timeout, args.record, args.by_route,
                         Serving(args.connect, args.vehicle, args.workers, args.device, args.precision),
                         args.repetition)
        text = table(paths)
    except (ServiceExited, ResultsError, PartsFailed) as exc:
        print(f"evaluate: {exc}", file=sys.stderr)
        return 1
    if args.time_limit:
        text += f"\n\nEvery route cut after {args.time_limit:g} s of driving, the expert's too."
    publish(text, args.table)
    failed = [line for path in paths for line in failed_routes(json.loads(path.read_text()))]
    if failed:
        print(f"evaluate: {len(failed)} route(s) ended because the service stopped answering (scored on what was "
              "driven; the same command drives them again):\n  " + "\n  ".join(failed), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
