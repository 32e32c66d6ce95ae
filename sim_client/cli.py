"""`m2da-sim`: drive benchmark routes in the simulator and score them like the CARLA leaderboard.

    m2da-sim run --suite smoke --agent expert [--repetitions N] [--out results.json] [--render DIR]
    m2da-sim run --routes my_routes.json --agent expert
    m2da-sim run --seed 42                      # a random route in the town of seed 42
    m2da-sim run --suite smoke --agent service --connect tcp/127.0.0.1:7447 [--realtime] [--jpeg]
    m2da-sim collect --towns 101 102 --frames 20000 --out data/train   # expert data for training
    m2da-sim relabel data/train                 # recompute its traffic labels after a label change
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from client.errors import WireError
from client.session import ZenohSettings

from .collect import CollectConfig, collect, relabel
from .make_suites import TRAINING_TOWNS
from .route import RouteError
from .run import SUITES, ExpertAgent, Recording, failed_routes, load_suite, random_spec, run_suite, summary_table
from .service_agent import ANSWER_TIMEOUT_S

AGENTS = ("expert", "service")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="m2da-sim", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="drive routes and print their scores")
    which = run.add_mutually_exclusive_group(required=True)
    which.add_argument("--suite", choices=SUITES)
    which.add_argument("--routes", help="a route file (JSON, see sim_client/suites/*.json)")
    which.add_argument("--seed", type=int, help="one random 300-600 m route in the town of this seed")
    run.add_argument("--agent", choices=AGENTS, default="expert",
                     help="expert: the privileged rule-based driver; service: the M2DA service over Zenoh")
    run.add_argument("--repetitions", type=int, default=1)
    run.add_argument("--out", type=Path, help="write the results JSON (leaderboard layout) here")
    run.add_argument("--render", type=Path, help="write sample frames as PNG into this folder")
    run.add_argument("--only", type=int, nargs="+", help="run only these route indices")
    run.add_argument("--record", type=Path, metavar="FILE.mcap",
                     help="record each drive to MCAP (several routes: FILE_<route>_r<rep>.mcap)")
    run.add_argument("--time-limit", type=float, metavar="SECONDS",
                     help="end each route after this much simulated time (a quick look, not a benchmark score)")
    svc = run.add_argument_group("service agent")
    svc.add_argument("--vehicle", default="ego", help="this vehicle's id on the wire")
    svc.add_argument("--namespace", default="m2da")
    svc.add_argument("--answer-timeout", type=float, default=ANSWER_TIMEOUT_S, metavar="SECONDS",
                     help="lockstep: a service silent this long for a frame ends the route as 'Failed - Agent "
                          "crashed' (exit code 3 once every route is done)")
    svc.add_argument("--realtime", action="store_true", help="step at 20 Hz wall-clock, apply the newest control")
    svc.add_argument("--jpeg", action="store_true", help="send cameras as JPEG CompressedImage instead of RawImage")
    svc.add_argument("--wait-service", type=float, default=60.0, help="seconds to wait for a service to be up")
    ZenohSettings.add_arguments(run)
    col = sub.add_parser("collect", help="expert driving data for training, in training towns (see collect.py)")
    col.add_argument("--out", type=Path, required=True, help="folder of shards; a run there resumes")
    col.add_argument("--towns", type=int, nargs="+", default=list(TRAINING_TOWNS), help="training town seeds")
    col.add_argument("--frames", type=int, default=1000, help="frames in all (2 Hz)")
    col.add_argument("--seed", type=int, default=0)
    col.add_argument("--late-stop-share", type=float, default=0.0,
                     help="share of lights the expert stands for in the crosswalk, past the line (0-1)")
    col.add_argument("--green-wait-share", type=float, default=0.0,
                     help="share of lights at which the expert, having stood for it, waits into the green (0-1)")
    col.add_argument("--green-wait-s", type=float, nargs=2, default=(1.0, 4.0), metavar=("LOW", "HIGH"),
                     help="how long it waits there (s, uniform; under the 10 s green)")
    rel = sub.add_parser("relabel", help="recompute a collect folder's traffic labels by replaying its drives")
    rel.add_argument("folder", type=Path)
    rel.add_argument("--seed", type=int, help="the collect run's --seed (only for folders whose manifest lacks it)")
    args = parser.parse_args(argv)
    if args.command == "relabel":
        try:
            print(json.dumps(relabel(args.folder, args.seed), indent=1))
        except ValueError as exc:  # DataError included
            print(f"m2da-sim relabel: {exc}", file=sys.stderr)
            return 2
        return 0
    if args.command == "collect":
        try:
            cfg = CollectConfig(args.out, tuple(args.towns), args.frames, args.seed,
                                late_stop_share=args.late_stop_share, green_wait_share=args.green_wait_share,
                                green_wait_s=tuple(args.green_wait_s))
        except ValueError as exc:
            parser.error(str(exc))
        try:
            print(json.dumps(collect(cfg), indent=1))
        except ValueError as exc:  # a resumed folder of other settings, a corrupt manifest or shard
            print(f"m2da-sim collect: {exc}", file=sys.stderr)
            return 2
        return 0
    if args.repetitions < 1:
        parser.error(f"--repetitions={args.repetitions}: expected at least 1")
    if args.time_limit is not None and not args.time_limit > 0:
        parser.error(f"--time-limit={args.time_limit}: expected > 0 seconds")
    if not args.answer_timeout > 0:
        parser.error(f"--answer-timeout={args.answer_timeout}: expected > 0 seconds")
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
    recording = Recording(args.record, args.jpeg, args.namespace, args.vehicle,
                          {"suite": args.suite or args.routes or f"seed {args.seed}"}) if args.record else None
    if args.agent == "expert":
        out = run_suite(routes, ExpertAgent, args.repetitions, args.render, time_limit_s=args.time_limit,
                        recording=recording)
    else:
        try:
            out = run_with_service(args, routes, recording)
        except WireError as exc:
            print(f"m2da-sim: {exc}", file=sys.stderr)
            return 2
        if out is None:
            return 3
    print(summary_table(out))
    for r in out["_checkpoint"]["records"]:
        if "recording" in r:
            print(f"recording: {r['recording']['path']}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=1))
        print(f"results: {args.out}")
    return 3 if failed_routes(out) else 0


def service_metadata(info: dict) -> dict:
    """What a recording keeps of the service that drove: checkpoint, digest, id, crop, and
    the model config it ran with (JSON; `m2da-mcap controller` steps the controller with it)."""
    model = info.get("model", {})
    camera = model.get("camera", {})
    return {"checkpoint": info.get("checkpoint", {}).get("path"), "checkpoint_digest":
            info.get("checkpoint", {}).get("digest"), "service_id": info.get("service_id"),
            "front_crop_fraction": camera.get("front_crop", 7) / camera.get("front_resize", 8),
            "model_config": json.dumps(model, sort_keys=True)}


def run_with_service(args, routes: list[dict], recording: Recording | None) -> dict | None:
    """Drive the routes through the service; None (and a message) when no service is up. A
    route whose service stopped answering is 'Failed - Agent crashed' in the results."""
    from client.client import M2DAClient

    from .service_agent import ServiceAgent

    with M2DAClient(args.vehicle, ZenohSettings.from_args(args).config(), args.namespace, jpeg=args.jpeg,
                    block=not args.realtime) as client:  # real time drops a late frame; lockstep must not
        if not client.wait_for_service(args.wait_service):
            print(f"m2da-sim: no M2DA service answered on namespace {args.namespace!r} within "
                  f"{args.wait_service:.0f} s (is m2da-service running and reachable?)", file=sys.stderr)
            return None
        info = client.info()
        for i in info:
            ck = i.get("checkpoint", {})
            print(f"service {i.get('service_id')}: checkpoint {ck.get('path')} digest {str(ck.get('digest'))[:12]} "
                  f"({'trained' if ck.get('trained') else 'UNTRAINED: random weights, do not expect it to drive'})")
        if recording is not None and info:
            recording.metadata.update(service_metadata(info[0]))
        out = run_suite(routes, lambda: ServiceAgent(client, args.answer_timeout, args.realtime),
                        args.repetitions, args.render, time_limit_s=args.time_limit, recording=recording)
        out["service"] = info
        return out


if __name__ == "__main__":
    sys.exit(main())
