"""Position-controlled joints: each drive tracks its command with a first-order lag, saturated
at the joint's velocity limit and stopped hard at its position limits."""

from __future__ import annotations

import math

import numpy as np


class ServoJoints:
    def __init__(self, q0, lower, upper, velocity_limit, time_constant_s: float, dt: float):
        self.q = np.array(q0, dtype=float)
        self.dq = np.zeros_like(self.q)
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self.step_limit = np.asarray(velocity_limit, dtype=float) * dt
        self.gain = 1.0 - math.exp(-dt / time_constant_s)  # exact discretisation of the lag
        self.dt = dt

    def step(self, q_cmd: np.ndarray) -> None:
        step = self.gain * (q_cmd - self.q)
        step = np.minimum(np.maximum(step, -self.step_limit), self.step_limit)
        q_new = np.minimum(np.maximum(self.q + step, self.lower), self.upper)
        self.dq = (q_new - self.q) / self.dt
        self.q = q_new
