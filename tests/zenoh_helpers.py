"""Loopback Zenoh helpers for tests: free ports, and processes started and stopped cleanly."""

import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager

import numpy as np

from client.client import Frame
from client.messages import State


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, timeout: float = 60.0) -> None:
    """Until something listens on 127.0.0.1:port (a router that is still starting)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return
        except OSError:
            if time.monotonic() > deadline:
                raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout} s") from None
            time.sleep(0.1)


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


@contextmanager
def running(args: list[str]):
    """A `python -m ...` subprocess, SIGTERMed at the end; its exit code must be 0. A failure
    inside the block carries the end of the process's log, which often says why."""
    proc = subprocess.Popen([sys.executable, "-m", *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        yield proc
    except BaseException as exc:
        exc.add_note(f"{args[0]}'s log:\n{stop(proc)[-3000:]}")
        raise
    out = stop(proc)
    assert proc.returncode == 0, f"{args[0]} exited with {proc.returncode}:\n{out[-3000:]}"


def stop(proc: subprocess.Popen) -> str:
    """SIGTERM the process if it still runs; its output."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    return proc.communicate(timeout=30)[0]


def sensor_frame(stamp: int, rng: np.random.Generator, size=(600, 800), points: int = 3000) -> Frame:
    images = {c: rng.integers(0, 255, (*size, 3), dtype=np.uint8) for c in ("left", "front", "right")}
    lidar = rng.normal(0, 8, (points, 4)).astype(np.float32)
    return Frame(stamp, images, lidar, State(stamp, [0.0, 0.0, 0.0], 2.0, [10.0, 0.5], "follow"))
