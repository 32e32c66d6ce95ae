"""An `m2da-service` of our own on loopback, for one-machine runs (`make demo`, evaluations).

    with local_service("checkpoints/m2da_lite.safetensors") as (client, info):
        ...  # client: an M2DAClient peered with the service; info: its `info` answer

The service runs in a subprocess in peer mode on a free port; it is stopped with SIGTERM at
the end, so it closes its Zenoh session. So is it when this process is sent SIGTERM (`kill`,
`timeout`) while the service runs: without that, the service outlived an evaluation killed
that way, holding its memory and port.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
from contextlib import contextmanager

from client.client import M2DAClient
from client.session import zenoh_config


class ServiceExited(RuntimeError):
    """The service process ended before it answered."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def local_service(checkpoint: str, init_untrained: str | None = None, extra_args: tuple[str, ...] = (),
                  vehicle: str = "ego"):
    """Yields (client, info of the service). init_untrained: a preset to create the
    checkpoint with when the file is missing."""
    service_port, vehicle_port = free_port(), free_port()
    cmd = [sys.executable, "-m", "service", "--listen", f"tcp/127.0.0.1:{service_port}", "--checkpoint", checkpoint,
           *(["--init-untrained", init_untrained] if init_untrained else []), *extra_args]
    service = subprocess.Popen(cmd)
    on_main = threading.current_thread() is threading.main_thread()  # only there may signals be handled
    previous = signal.signal(signal.SIGTERM, _exit_on_sigterm) if on_main else None
    try:
        config = zenoh_config(listen=[f"tcp/127.0.0.1:{vehicle_port}"], connect=[f"tcp/127.0.0.1:{service_port}"])
        with M2DAClient(vehicle, config, block=True) as client:  # lockstep: every frame gets through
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


def _exit_on_sigterm(signum, frame):
    """SIGTERM as SystemExit, so that the `finally` above stops the service."""
    raise SystemExit(128 + signum)
