"""The simulated vehicle driven by the M2DA service over Zenoh.

Each step publishes the three cameras, the LiDAR and the ego state (GNSS position,
compass, speed, target point, command) with the step's stamp. Lockstep (default): wait
for the control of that stamp while the simulated clock stands still, so a slow model or
a busy CPU costs wall time, not the drive (as CARLA's synchronous mode); a service silent
for `timeout_s`, or gone (no service's liveliness token left), ends the route with
`NoAnswer` (the route is 'Failed - Agent crashed', see run.py); so does a route that starts
with no service up. Real time: step at 20 Hz of wall-clock
time and apply the newest control that has come back (a control older than `max_age_s`
of simulation time brakes instead, and is counted); a frame without one once no service is
up ends the route with `NoAnswer`.
"""

from __future__ import annotations

import time
from typing import NoReturn

import numpy as np

from client.client import Frame, M2DAClient
from client.messages import State

from .run import AgentFailed
from .sensors import SensorFrame
from .vehicle import DT
from .world import World


def wire_frame(frame: SensorFrame) -> Frame:
    """The simulator's sensor frame as a vehicle sends it: cameras, LiDAR, and the state it
    knows (GNSS position and compass, speed, target point, command)."""
    state = State(frame.stamp, [float(frame.gnss[0]), float(frame.gnss[1]), float(frame.compass)],
                  float(frame.speed), [float(v) for v in frame.target_point], frame.command)
    return Frame(frame.stamp, frame.images, frame.lidar, state)


ANSWER_TIMEOUT_S = 60.0  # lockstep: a service silent this long for a frame is gone
SETUP_WAIT_S = 5.0  # at most this long for a service to be up when a route starts


class NoAnswer(AgentFailed):
    """No service at a route's start, or no control for a frame: in lockstep within the
    timeout or before the service left, in real time once no service is up."""


class ServiceAgent:
    needs_sensors = True

    def __init__(self, client: M2DAClient, timeout_s: float = ANSWER_TIMEOUT_S, realtime: bool = False,
                 max_age_s: float = 0.5):
        if not timeout_s > 0:
            raise ValueError(f"timeout_s={timeout_s!r}: expected > 0")
        self.client, self.timeout_s, self.realtime, self.max_age_s = client, timeout_s, realtime, max_age_s

    def reset(self, world: World) -> None:
        self.frames = self.timeouts = self.overruns = 0
        self.reasons: dict[str, int] = {}
        self.latencies: list[float] = []
        self.sent: dict[int, float] = {}  # real time: stamp -> when it was sent, until answered
        self.next_tick = time.monotonic()
        self.last_payloads, self.last_stamp, self.last_response = {}, None, None
        wait_s = min(self.timeout_s, SETUP_WAIT_S)
        if not self.client.wait_for_service(wait_s):
            raise NoAnswer(f"vehicle {self.client.vehicle!r}: no M2DA service is up at the start of the route "
                           f"(waited {wait_s:g} s)")

    def act(self, world: World, frame: SensorFrame | None) -> tuple[float, float, float]:
        if frame is None:
            raise ValueError("ServiceAgent needs the sensors of every step")
        payloads = self.client.encode(wire_frame(frame))
        sent = time.perf_counter()
        self.client.publish(payloads)
        self.last_payloads, self.last_stamp = payloads, frame.stamp
        self.frames += 1
        if self.realtime:
            self.sent[frame.stamp] = sent
            response = self.client.latest()
            if response is not None and not 0 <= frame.stamp - response.stamp <= self.max_age_s * 1e9:
                response = None
            if response is not None and response.stamp in self.sent:
                self.latencies.append((response.received - self.sent[response.stamp]) * 1e3)
            self.sent = {k: v for k, v in self.sent.items() if k > (response.stamp if response else -1)}
            if response is None and not self.client.services:  # late: brake; gone: the route ends
                self._lost(frame, "in real time: the service left")
            self._tick()
        else:
            response = self.client.wait(frame.stamp, self.timeout_s, while_served=True)
            if response is None:
                self._lost(frame, f"within {self.timeout_s:g} s, though the service is up" if self.client.services
                           else "before the service left")
            if response.received:
                self.latencies.append((response.received - sent) * 1e3)
        if response is None:
            self.timeouts += 1
            return 0.0, 0.0, 1.0
        self.last_response = response
        c = response.control
        self.reasons[c.reason] = self.reasons.get(c.reason, 0) + 1
        return c.steer, c.throttle, c.brake

    def _lost(self, frame: SensorFrame, why: str) -> NoReturn:
        raise NoAnswer(f"vehicle {self.client.vehicle!r}: no control for frame {frame.stamp} "
                       f"({frame.stamp * 1e-9:.2f} s into the route) {why}; its log says why")

    def _tick(self) -> None:
        self.next_tick += DT
        left = self.next_tick - time.monotonic()
        if left > 0:
            time.sleep(left)
        else:
            self.overruns += 1
            self.next_tick = time.monotonic()

    def report(self) -> dict:
        """What the route's record keeps of the service: frames, missed answers, reasons, latency."""
        lat = np.array(self.latencies) if self.latencies else np.zeros(1)
        return {"frames": self.frames, "no_answer": self.timeouts, "reasons": dict(sorted(self.reasons.items())),
                "latency_ms": {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99))},
                "mode": "realtime" if self.realtime else "lockstep", "overruns": self.overruns}
