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

from .demo import DEFAULT_CHECKPOINT
from .local_service import free_port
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
    e2e, per_stage = [], {}
    for i in range(count):
        stamp = base + i * 50_000_000
        payloads = client.encode(restamp(frames[i % len(frames)], stamp))
        sent = time.perf_counter()
        client.publish(payloads)
        r = client.wait(stamp, 30)
        if r is None or not r.received:
            raise RuntimeError(f"no complete answer for frame {i}")
        e2e.append((r.received - sent) * 1e3)
        for k, ms in r.control.timings_ms.items():
            per_stage.setdefault(k, []).append(ms)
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


def echo_server(port: int, seconds: float = 600.0) -> None:
    """The transport floor: a bare Zenoh peer that answers each complete frame (five parts)
    at once with a brake control and nothing else, so the client measures Zenoh alone."""
    import zenoh

    from client.keys import SENSOR_TOPICS, Keys
    from client.messages import Control

    keys, lock, seen = Keys(), threading.Lock(), {}
    with zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"])) as session:
        def on_part(sample):
            vehicle, topic = keys.parse(str(sample.key_expr))
            payload = sample.payload.to_bytes()  # the copy every receiver makes
            with lock:
                parts = seen.setdefault(vehicle, [])
                parts.append(State.decode(payload).stamp if topic == "state" else None)
                if len(parts) < len(SENSOR_TOPICS):
                    return
                stamp = next(p for p in parts if p is not None)
                seen[vehicle] = []
            session.put(keys.vehicle(vehicle, "control"), Control.brake_for(stamp, "cruise").encode())

        subs = [session.declare_subscriber(keys.all_vehicles(t), on_part) for t in SENSOR_TOPICS]
        token = session.liveliness().declare_token(keys.service("echo"))
        time.sleep(seconds)
        token.undeclare()
        for sub in subs:
            sub.undeclare()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench_service", description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=DEFAULT_CHECKPOINT)
    parser.add_argument("--frames", type=int, default=100, help="frames timed per encoding")
    parser.add_argument("--seconds", type=float, default=15.0, help="length of each throughput run")
    parser.add_argument("--threads", type=int, default=2, help="the service's torch threads")
    parser.add_argument("--echo-server", type=int, metavar="PORT", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    sys.setswitchinterval(2e-4)  # as the service does: quick GIL hand-over from Zenoh's callbacks
    if args.echo_server:
        echo_server(args.echo_server)
        return 0
    print("rendering frames ...", flush=True)
    frames = sim_frames(20)
    points = np.mean([len(f.lidar) for f in frames])
    print(f"frames: 3 cameras 800x600 and {points:.0f} LiDAR points on average; service: {args.checkpoint}, "
          f"{args.threads} torch threads; lockstep on loopback (peer to peer)")
    echo = measure(lambda port: ["sim_client.bench_service", "--echo-server", str(port)], frames, 10, args.frames)
    served = measure(lambda port: ["service", "--checkpoint", args.checkpoint, "--init-untrained", "lite", "--threads",
                                   str(args.threads), "--listen", f"tcp/127.0.0.1:{port}"],
                     frames, 10, args.frames, throughput_s=args.seconds)
    for name in ("raw", "jpeg"):
        m, floor = served[name], echo[name]["e2e"]
        over = m["e2e"] - m["forward_ms"]
        print(f"\n{name}: end to end p50 {np.median(m['e2e']):.1f} ms, p99 {np.percentile(m['e2e'], 99):.1f}; "
              f"forward p50 {np.median(m['forward_ms']):.1f}; overhead (end to end - forward) p50 "
              f"{np.median(over):.2f}, p99 {np.percentile(over, 99):.2f}")
        print(f"  Zenoh alone (the same bytes answered by a bare peer): p50 {np.median(floor):.2f}, "
              f"p99 {np.percentile(floor, 99):.2f}")
        print("  service stages p50: " + ", ".join(f"{k[:-3]} {np.median(m[k]):.2f}" for k in STAGES)
              + f"; first part to frame complete {np.median(m['assemble_ms']):.2f}"
              + " (decode and input are per frame, summed over parts that run in parallel callbacks)")
    for vehicles, fps in served["throughput"].items():
        print(f"{vehicles} vehicle(s), raw, each in lockstep: {fps:.1f} frames/s served")
    return 0


def measure(command, frames: list[Frame], warmup: int, count: int, throughput_s: float = 0.0) -> dict:
    """Start `python -m <command(port)>` (it listens on that loopback port), time raw and JPEG
    frames against it, and (throughput_s > 0) frames per second for 1, 2 and 4 vehicles."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen([sys.executable, "-m", *command(port)], stderr=subprocess.DEVNULL)

    def config_for():
        return zenoh_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[endpoint])

    out: dict = {}
    try:
        for jpeg in (False, True):
            with M2DAClient("bench", config_for(), jpeg=jpeg) as client:
                if not client.wait_for_service(120):
                    raise RuntimeError(f"{command(port)[0]} did not come up")
                latency(client, frames, warmup, 10**11 * (1 + jpeg))
                out["jpeg" if jpeg else "raw"] = latency(client, frames, count, 10**11 * (3 + jpeg))
        if throughput_s:
            out["throughput"] = {n: throughput(config_for, n, frames, throughput_s, jpeg=False) for n in (1, 2, 4)}
    finally:
        proc.terminate()
        proc.wait(30)
    return out

if __name__ == "__main__":
    sys.exit(main())
