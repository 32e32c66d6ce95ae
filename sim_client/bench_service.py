"""Benchmark of the service on loopback: `python -m sim_client.bench_service`.

Frames are the simulator's own (three 800x600 cameras, about 30k LiDAR points) of a smoke
route, sent once as RawImage and once as JPEG CompressedImage, in lockstep (send, wait for
the control). Prints end-to-end latency (publish -> complete answer received) p50 / p99,
the model's forward time, and the service's overhead (the difference) split into decode,
preprocess, postprocess and publish (the rest is transport and wake-ups); then frames per
second served for 1, 2 and 4 vehicles at once. The service runs in a subprocess, as in
deployment, with the checkpoint at the default path (an untrained lite one is created
there if missing).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import threading
import time

import numpy as np

from client.client import Frame, M2DAClient
from client.messages import State
from client.session import zenoh_config

from .demo import DEFAULT_CHECKPOINT, free_port
from .run import load_suite, make_episode
from .sensors import Sensors

STAGES = ("decode_ms", "input_ms", "preprocess_ms", "postprocess_ms", "publish_ms")


def sim_frames(count: int) -> list[Frame]:
    """`count` consecutive frames of smoke route 0, 0.5 s of driving apart (the expert drives)."""
    from .expert import Expert

    world = make_episode(load_suite("smoke")[0]).world
    sensors, expert = Sensors(world), Expert(world)
    frames = []
    for i in range(count * 10):
        if i % 10 == 0:
            f = sensors.read()
            state = State(f.stamp, [*map(float, f.gnss), float(f.compass)], float(f.speed),
                          [float(v) for v in f.target_point], f.command)
            frames.append(Frame(f.stamp, f.images, f.lidar, state))
        c = expert.act()
        world.step(c.steer, c.throttle, c.brake)
    return frames


def restamp(frame: Frame, stamp: int) -> Frame:
    s = frame.state
    return Frame(stamp, frame.images, frame.lidar, State(stamp, s.pose, s.speed, s.target_point, s.command))


def latency(client: M2DAClient, frames: list[Frame], count: int, base: int) -> dict:
    e2e, per_stage = [], {k: [] for k in ("forward_ms", "assemble_ms", "wait_ms", *STAGES)}
    for i in range(count):
        stamp = base + i * 50_000_000
        payloads = client.encode(restamp(frames[i % len(frames)], stamp))
        sent = time.perf_counter()
        client.publish(payloads)
        r = client.wait(stamp, 30)
        if r is None or not r.received:
            raise RuntimeError(f"no complete answer for frame {i}")
        e2e.append((r.received - sent) * 1e3)
        for k in per_stage:
            if k in r.control.timings_ms:
                per_stage[k].append(r.control.timings_ms[k])
    return {"e2e": np.array(e2e), **{k: np.array(v) for k, v in per_stage.items()}}


def throughput(config_for, vehicles: int, frames: list[Frame], seconds: float, jpeg: bool) -> float:
    """Frames per second answered in all, each vehicle sending its next frame when answered."""
    counts = [0] * vehicles
    start, stop = threading.Barrier(vehicles + 1), threading.Event()

    def drive(k: int) -> None:
        with M2DAClient(f"bench-{k}", config_for(), jpeg=jpeg) as c:
            c.wait_for_service(30)
            start.wait()
            i = 0
            while not stop.is_set():
                stamp = 10**12 + i * 50_000_000
                c.send(restamp(frames[(i + k) % len(frames)], stamp))
                if c.wait(stamp, 30) is not None:
                    counts[k] += 1
                i += 1

    threads = [threading.Thread(target=drive, args=(k,)) for k in range(vehicles)]
    for t in threads:
        t.start()
    start.wait()
    t0 = time.perf_counter()
    time.sleep(seconds)
    done = sum(counts)
    elapsed = time.perf_counter() - t0
    stop.set()
    for t in threads:
        t.join()
    return done / elapsed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench_service", description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=DEFAULT_CHECKPOINT)
    parser.add_argument("--frames", type=int, default=100, help="frames timed per encoding")
    parser.add_argument("--seconds", type=float, default=15.0, help="length of each throughput run")
    parser.add_argument("--threads", type=int, default=2, help="the service's torch threads")
    args = parser.parse_args(argv)
    print("rendering frames ...", flush=True)
    frames = sim_frames(20)
    points = np.mean([len(f.lidar) for f in frames])
    port = free_port()
    service = subprocess.Popen([sys.executable, "-m", "service", "--listen", f"tcp/127.0.0.1:{port}", "--checkpoint",
                                args.checkpoint, "--init-untrained", "lite", "--threads", str(args.threads)],
                               stderr=subprocess.DEVNULL)

    def config_for():
        return zenoh_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[f"tcp/127.0.0.1:{port}"])

    try:
        print(f"frames: 3 cameras 800x600, {points:.0f} LiDAR points on average; service threads {args.threads}")
        print(f"{'encoding':<10}{'e2e p50':>9}{'p99':>8}{'forward p50':>13}{'overhead p50':>14}{'p99':>8}"
              + "".join(f"{k[:-3] + ' p50':>16}" for k in STAGES) + f"{'rest p50':>10}   (ms)")
        for jpeg in (False, True):
            with M2DAClient("bench", config_for(), jpeg=jpeg) as client:
                if not client.wait_for_service(120):
                    raise RuntimeError("the service did not come up")
                latency(client, frames, 10, 10**11 * (1 + jpeg))  # warm-up
                m = latency(client, frames, args.frames, 10**11 * (3 + jpeg))
            over = m["e2e"] - m["forward_ms"]
            stages = [float(np.median(m[k])) for k in STAGES]
            print(f"  first part to frame complete p50 {np.median(m['assemble_ms']):.2f} ms, to taken by the model "
                  f"{np.median(m['wait_ms']):.2f} ms")
            print(f"{'jpeg' if jpeg else 'raw':<10}{np.median(m['e2e']):>9.1f}{np.percentile(m['e2e'], 99):>8.1f}"
                  f"{np.median(m['forward_ms']):>13.1f}{np.median(over):>14.2f}{np.percentile(over, 99):>8.2f}"
                  + "".join(f"{s:>16.2f}" for s in stages) + f"{np.median(over) - sum(stages):>10.2f}")
        for vehicles in (1, 2, 4):
            fps = throughput(config_for, vehicles, frames, args.seconds, jpeg=False)
            print(f"{vehicles} vehicle(s), raw, lockstep: {fps:.1f} frames/s served")
    finally:
        service.terminate()
        service.wait(30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
