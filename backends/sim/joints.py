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
        self._neg_step_limit = -self.step_limit
        self.gain = 1.0 - math.exp(-dt / time_constant_s)  # exact discretisation of the lag
        self.dt = dt

    def step(self, q_cmd: np.ndarray) -> None:
        # in place on fresh arrays: this runs every simulation step (q and dq are new arrays
        # each step, so a Measurement holding the previous ones is not changed)
        q = self.q
        step = q_cmd - q
        step *= self.gain
        np.maximum(step, self._neg_step_limit, out=step)
        np.minimum(step, self.step_limit, out=step)
        q_new = q + step
        np.maximum(q_new, self.lower, out=q_new)
        np.minimum(q_new, self.upper, out=q_new)
        dq = q_new - q
        dq /= self.dt
        self.dq = dq
        self.q = q_new
