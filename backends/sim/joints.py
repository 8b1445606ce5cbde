"""Position-controlled joints: each drive tracks its command with a first-order lag, saturated
at the joint's velocity limit and stopped hard at its position limits."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def servo_step(q, q_cmd, lower, upper, step_limit, gain, dt, q_new, dq_new):
    """One servo period: write the new positions and velocities; return False (writing nothing)
    if q_cmd holds a non-finite number."""
    n = q.shape[0]
    for i in range(n):
        if not math.isfinite(q_cmd[i]):
            return False
    for i in range(n):
        step = min(max((q_cmd[i] - q[i]) * gain, -step_limit[i]), step_limit[i])
        qi = min(max(q[i] + step, lower[i]), upper[i])
        q_new[i] = qi
        dq_new[i] = (qi - q[i]) / dt
    return True


class ServoJoints:
    def __init__(self, q0, lower, upper, velocity_limit, time_constant_s: float, dt: float):
        self.q = np.array(q0, dtype=float)
        self.dq = np.zeros_like(self.q)
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self.step_limit = np.asarray(velocity_limit, dtype=float) * dt
        self.gain = 1.0 - math.exp(-dt / time_constant_s)  # exact discretisation of the lag
        self.dt = dt

    def step(self, q_cmd: np.ndarray) -> bool:
        """Advance one period towards q_cmd; False (and nothing changed) if q_cmd is not finite.

        q and dq are new arrays each step, so a Measurement holding the previous ones is not
        changed."""
        q_new, dq_new = np.empty_like(self.q), np.empty_like(self.q)
        if not servo_step(
            self.q,
            q_cmd,
            self.lower,
            self.upper,
            self.step_limit,
            self.gain,
            self.dt,
            q_new,
            dq_new,
        ):
            return False
        self.q, self.dq = q_new, dq_new
        return True
