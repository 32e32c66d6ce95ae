"""Kinematic bicycle with car-like limits, driven by steer / throttle / brake at 20 Hz.

Steer +1 turns left (REP-103, counter-clockwise yaw), the steering angle following the
command at a limited rate; throttle and brake map to longitudinal acceleration, with
rolling resistance and drag, and speed never goes negative (no reverse).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from m2da.geometry import wrap_angle

DT = 0.05  # s, 20 Hz


@dataclass(frozen=True)
class VehicleParams:
    length: float = 4.6
    width: float = 1.9
    height: float = 1.5
    wheelbase: float = 2.8
    max_steer: float = math.radians(35)  # front wheel angle at steer = 1
    steer_rate: float = math.radians(180)  # rad/s the wheel angle can change
    max_accel: float = 3.5  # m/s^2 at full throttle
    max_brake: float = 8.0  # m/s^2 at full brake
    drag: float = 0.0015  # 1/m, quadratic air drag
    rolling: float = 0.15  # m/s^2
    max_speed: float = 25.0


@dataclass
class VehicleState:
    """Rear-axle-independent state: centre x, y (m, world), yaw (rad), speed (m/s), wheel angle (rad)."""

    x: float
    y: float
    yaw: float
    speed: float = 0.0
    steer_angle: float = 0.0
    accel: float = 0.0
    yaw_rate: float = 0.0

    @property
    def position(self) -> np.ndarray:
        return np.array([self.x, self.y])

    def box(self, params: VehicleParams) -> np.ndarray:
        return np.array([self.x, self.y, self.yaw, params.length, params.width])


def check_control(steer: float, throttle: float, brake: float) -> None:
    for name, value, lo in (("steer", steer, -1.0), ("throttle", throttle, 0.0), ("brake", brake, 0.0)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= 1.0):
            raise ValueError(f"{name}={value!r}: expected a number in [{lo:g}, 1]")


def step(state: VehicleState, steer: float, throttle: float, brake: float, params: VehicleParams,
         dt: float = DT) -> VehicleState:
    """Advance one step; controls are validated (steer in [-1, 1], throttle and brake in [0, 1])."""
    check_control(steer, throttle, brake)
    target = steer * params.max_steer
    rate = params.steer_rate * dt
    delta = state.steer_angle + min(max(target - state.steer_angle, -rate), rate)
    accel = throttle * params.max_accel - brake * params.max_brake
    resist = params.rolling + params.drag * state.speed ** 2 if state.speed > 0 else 0.0
    speed = min(max(state.speed + (accel - resist) * dt, 0.0), params.max_speed)
    mean_speed = (state.speed + speed) / 2
    yaw_rate = mean_speed * math.tan(delta) / params.wheelbase
    yaw = state.yaw + yaw_rate * dt
    mid = (state.yaw + yaw) / 2
    return VehicleState(state.x + mean_speed * math.cos(mid) * dt, state.y + mean_speed * math.sin(mid) * dt,
                        wrap_angle(yaw), speed, delta, (speed - state.speed) / dt,
                        yaw_rate)
