"""`make demo`: the embedded default on one machine. Starts `m2da-service` (peer mode on a
free loopback port, the trained `lite` checkpoint that ships at the default path; an
untrained one is created there if that file is missing), drives the smoke suite through it
with one simulated vehicle, prints the scores and says plainly whether the checkpoint is
trained. The service is stopped at the end (SIGTERM, so it closes its Zenoh session).

    python -m sim_client.demo [--checkpoint PATH] [--suite smoke] [--only 0] [--out results.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .cli import service_metadata
from .local_service import ServiceExited, local_service
from .run import SUITES, Recording, failed_routes, load_suite, run_suite, summary_table
from .service_agent import ServiceAgent

DEFAULT_CHECKPOINT = "checkpoints/m2da_lite.safetensors"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="m2da-demo", description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=DEFAULT_CHECKPOINT)
    parser.add_argument("--suite", choices=SUITES, default="smoke")
    parser.add_argument("--only", type=int, nargs="+", help="only these route indices")
    parser.add_argument("--out", type=Path, default=Path("runs/demo/results.json"))
    parser.add_argument("--record", type=Path, default=Path("runs/demo/drive.mcap"),
                        help="MCAP recording (one file per route: drive_<route>_r0.mcap)")
    parser.add_argument("--time-limit", type=float, default=120.0,
                        help="seconds of simulated driving per route with a trained checkpoint (0: none); the expert "
                             "needs 59 and 88 s for the smoke routes, and a stuck model is not kept to its timeout")
    parser.add_argument("--untrained-limit", type=float, default=20.0,
                        help="seconds of simulated driving per route when the checkpoint is untrained (0: none)")
    args = parser.parse_args(argv)
    routes = load_suite(args.suite)
    if args.only:
        routes = [routes[i] for i in args.only]
    try:
        with local_service(args.checkpoint, init_untrained="lite") as (client, info):
            ckpt = info["checkpoint"]
            limit = (args.time_limit if ckpt.get("trained") else args.untrained_limit) or None
            if limit and ckpt.get("trained"):
                print(f"demo: each route is cut after {limit:g} s of driving (--time-limit 0: no cut)")
            elif limit:
                print(f"demo: the checkpoint is UNTRAINED; each route is cut short after {limit:g} s of driving "
                      "(an untrained model rarely moves, and would take minutes to be declared blocked)")
            recording = Recording(args.record, metadata={"suite": args.suite, **service_metadata(info)})
            out = run_suite(routes, lambda: ServiceAgent(client), 1, time_limit_s=limit, recording=recording)
            out["service"] = [info]
    except ServiceExited as exc:
        print(f"demo: {exc}", file=sys.stderr)
        return 1
    print(summary_table(out))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))
    print(f"results: {args.out}")
    for r in out["_checkpoint"]["records"]:
        print(f"recording: {r['recording']['path']} ({r['recording']['bytes'] / 1e6:.1f} MB; "
              f"inspect with m2da-mcap info / render)")
    if ckpt.get("trained"):
        print(f"checkpoint {ckpt.get('path')} (digest {str(ckpt.get('digest'))[:12]}) is TRAINED.")
    else:
        print(f"checkpoint {ckpt.get('path')} is UNTRAINED (random weights): these scores show the stack runs end "
              f"to end, not that it drives. The trained default ships as {DEFAULT_CHECKPOINT} (see its model card "
              f"beside it).")
    if failed_routes(out):
        print("demo: the service stopped answering (above); its routes are scored on what was driven", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
