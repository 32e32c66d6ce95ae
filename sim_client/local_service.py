"""An `m2da-service` for one-machine runs (`make demo`, evaluations), or one already running.

    with local_service("checkpoints/m2da_lite.safetensors") as (client, info):
        ...  # client: an M2DAClient peered with the service; info: its `info` answer
    with running_service("tcp/10.0.0.7:7447", "checkpoints/m2da_lite.safetensors") as (client, info):
        ...  # the same, with a service started elsewhere (another host, a GPU)

`local_service` runs the service in a subprocess in peer mode on a free port (or `port`); it
is stopped with SIGTERM at the end, so it closes its Zenoh session. So is it when this
process is sent SIGTERM (`kill`, `timeout`) while the service runs: without that, the
service outlived an evaluation killed that way, holding its memory and port.
`running_service` connects to a service it did not start, and refuses one that serves other
weights than the checkpoint file's.

The drives served so are lockstep, so nothing about them should hang on the machine's speed:
the service started here gives a frame's parts `PARTS_DEADLINE_MS` to arrive (its default,
100 ms, suits a car's real-time sensors; beside another drive, a test saw a frame's parts
come more than 3 s apart, and each such frame is a 'stale_input' brake).
"""

from __future__ import annotations

import hashlib
import signal
import socket
import subprocess
import sys
import threading
from contextlib import contextmanager

from client.client import M2DAClient
from client.session import zenoh_config

PARTS_DEADLINE_MS = 10_000


class ServiceExited(RuntimeError):
    """The service process ended before it answered."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def checkpoint_digest(path: str) -> str:
    """The file's sha256, as the service reports its checkpoint's."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def lockstep_client(vehicle: str, endpoint: str) -> M2DAClient:
    """A client of the service at `endpoint`, listening on a loopback port of its own (peers
    without multicast scouting need one each), that blocks rather than drop a frame:
    lockstep, every frame gets through."""
    return M2DAClient(vehicle, zenoh_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[endpoint]), block=True)


@contextmanager
def local_service(checkpoint: str, init_untrained: str | None = None, extra_args: tuple[str, ...] = (),
                  vehicle: str = "ego", port: int | None = None):
    """Yields (client, info of the service). init_untrained: a preset to create the
    checkpoint with when the file is missing; port: the service's loopback port (other
    vehicles may connect to tcp/127.0.0.1:<port>), a free one if None."""
    service_port = port or free_port()
    cmd = [sys.executable, "-m", "service", "--listen", f"tcp/127.0.0.1:{service_port}", "--checkpoint", checkpoint,
           "--deadline-ms", str(PARTS_DEADLINE_MS), *(["--init-untrained", init_untrained] if init_untrained else []),
           *extra_args]
    service = subprocess.Popen(cmd)
    on_main = threading.current_thread() is threading.main_thread()  # only there may signals be handled
    previous = signal.signal(signal.SIGTERM, _exit_on_sigterm) if on_main else None
    try:
        with lockstep_client(vehicle, f"tcp/127.0.0.1:{service_port}") as client:
            print(f"waiting for the service to load {checkpoint} ...", flush=True)
            while not client.wait_for_service(1.0):
                if service.poll() is not None:
                    raise ServiceExited(f"m2da-service exited with code {service.returncode} ({' '.join(cmd)})")
            yield client, client.info()[0]
    finally:
        service.terminate()
        service.wait(30)
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


@contextmanager
def running_service(endpoint: str, checkpoint: str, vehicle: str = "ego", wait_s: float = 60.0,
                    precision: str = "auto"):
    """Yields (client, info) of the one service reachable at `endpoint` once it is up; a
    ServiceExited if none answers within `wait_s`, if several do, if it serves other
    weights than `checkpoint` (its sha256 digest, as the service reports it), or if it runs
    another precision than `precision` (fp32 or bf16; 'auto': whichever it chose)."""
    want = checkpoint_digest(checkpoint)
    with lockstep_client(vehicle, endpoint) as client:
        if not client.wait_for_service(wait_s):
            raise ServiceExited(f"no m2da-service answered at {endpoint} within {wait_s:g} s")
        infos = client.info()
        if len(infos) != 1:
            raise ServiceExited(f"{len(infos)} m2da-services answer at {endpoint} "
                                f"({[i.get('service_id') for i in infos]}): expected exactly one")
        served = infos[0].get("checkpoint", {}).get("digest")
        if served != want:
            raise ServiceExited(f"the service at {endpoint} serves weights of digest {str(served)[:12]}, "
                                f"not {checkpoint} ({want[:12]})")
        if precision != "auto" and infos[0].get("precision") != precision:
            raise ServiceExited(f"the service at {endpoint} runs precision {infos[0].get('precision')!r}, "
                                f"not {precision!r}")
        yield client, infos[0]


def _exit_on_sigterm(signum, frame):
    """SIGTERM as SystemExit, so that the `finally` above stops the service."""
    raise SystemExit(128 + signum)
