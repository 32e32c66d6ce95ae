"""`m2da-router`: a Zenoh router as a Python process (no zenohd package is installable here).

    m2da-router --listen tcp/0.0.0.0:7447                  # every vehicle and service connects here
    m2da-router --zenoh-config deploy/router.json5

Vehicles and services then run in client mode with --connect to it. Stops cleanly on
SIGINT / SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from client.errors import ConfigError
from client.session import ZenohSettings, open_session

log = logging.getLogger("m2da.router")


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    parser = argparse.ArgumentParser(prog="m2da-router", description=__doc__.splitlines()[0])
    ZenohSettings.add_arguments(parser, mode="router")
    args = parser.parse_args(argv)
    settings = ZenohSettings.from_args(args, mode="router")
    if settings.mode != "router":
        parser.error(f"--mode {settings.mode}: m2da-router only runs in router mode")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = open_session(settings.config())
    except ConfigError as exc:
        print(f"m2da-router: {exc}", file=sys.stderr)
        return 2
    try:
        log.info("router %s listening on %s", session.info.zid(), settings.listen or "the config's endpoints")
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    log.info("stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
