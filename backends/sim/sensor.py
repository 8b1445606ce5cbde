"""Six-axis F/T sensor model (ATI Axia80-like): what the sensor reports, in its ATI load
convention (docs/conventions.md): weight of the tool + reaction of the environment + bias
(with slow drift) + white noise, quantised, saturated, sampled at its own rate and held.

`FTSensorModel` draws the random parts (bias, drift direction, noise blocks from the seeded
Generator) and packs the constants; `sense` is the compiled per-sample kernel (the plant kernel
calls it, the backend books each call with `noise_row` / `took`)."""

from __future__ import annotations

import numpy as np
from numba import njit

from controller.gravity import PayloadParams

from .config import SensorConfig

_BLOCK = 4096

# ---- constants vector layout ------------------------------------------------------------------
PERIOD = 0  # sample period [s]
WEIGHT = 1  # [3] weight of the payload in the base frame, m g d [N]
COM = 4  # [3] centre of mass in the sensor frame [m]
BIAS0 = 7  # [6] initial bias [N, N*m]
DRIFT = 13  # [6] bias drift rate [N/s, N*m/s]
QUANTUM = 19  # [6] resolution; used only when QUANTISED
INV_QUANTUM = 25  # [6]
RANGE = 31  # [6] saturation
QUANTISED = 37  # 1.0 when every axis has a resolution > 0
N_CONSTS = 38

# ---- state vector layout ----------------------------------------------------------------------
NEXT_T = 0  # robot time the next sample is due [s]
N_STATE = 1


@njit(cache=True)
def sense(K, St, t, R, reaction, noise, out):
    """Write a new reading to `out` and return True if a sample is due at robot time t (else
    return False and leave `out` alone).

    R: (3, 3) orientation of the sensor frame in the base frame. reaction: (6,) wrench the
    environment exerts on the tool, sensor frame and origin [N, N*m]. noise: (6,) this sample's
    white noise [N, N*m].
    """
    if t + 1e-12 < St[NEXT_T]:
        return False
    St[NEXT_T] += K[PERIOD]
    if St[NEXT_T] < t:  # the loop is slower than the sensor: resynchronise
        St[NEXT_T] = t + K[PERIOD]
    # weight in the sensor frame, f = R^T (m g d), and its moment c x f about the origin
    wx, wy, wz = K[WEIGHT], K[WEIGHT + 1], K[WEIGHT + 2]
    fx = R[0, 0] * wx + R[1, 0] * wy + R[2, 0] * wz
    fy = R[0, 1] * wx + R[1, 1] * wy + R[2, 1] * wz
    fz = R[0, 2] * wx + R[1, 2] * wy + R[2, 2] * wz
    cx, cy, cz = K[COM], K[COM + 1], K[COM + 2]
    load = (fx, fy, fz, cy * fz - cz * fy, cz * fx - cx * fz, cx * fy - cy * fx)
    quantised = K[QUANTISED] != 0.0
    for i in range(6):
        v = load[i] + reaction[i] + K[BIAS0 + i] + K[DRIFT + i] * t + noise[i]
        if quantised:
            v = np.rint(v * K[INV_QUANTUM + i]) * K[QUANTUM + i]  # rint: halves to even
        out[i] = min(max(v, -K[RANGE + i]), K[RANGE + i])
    return True


class FTSensorModel:
    def __init__(self, cfg: SensorConfig, payload: PayloadParams, rng: np.random.Generator):
        self.cfg = cfg
        self.payload = payload  # the true payload (the controller only knows its estimate)
        self.rng = rng
        b = np.concatenate(
            [
                rng.uniform(-cfg.bias_force_N, cfg.bias_force_N, 3),
                rng.uniform(-cfg.bias_torque_Nm, cfg.bias_torque_Nm, 3),
            ]
        )
        self.bias0 = b
        drift_dir = rng.normal(size=6)
        drift_dir[:3] *= cfg.drift_force_N_per_s / np.linalg.norm(drift_dir[:3])
        drift_dir[3:] *= cfg.drift_torque_Nm_per_s / np.linalg.norm(drift_dir[3:])
        self.drift = drift_dir
        self.sigma = np.array([cfg.noise_force_N] * 3 + [cfg.noise_torque_Nm] * 3)
        quantum = np.array([cfg.quantum_force_N] * 3 + [cfg.quantum_torque_Nm] * 3)
        quantised = bool((quantum > 0).all())
        K = np.zeros(N_CONSTS)
        K[PERIOD] = 1.0 / cfg.rate_hz
        K[WEIGHT : WEIGHT + 3] = payload.weight_base
        K[COM : COM + 3] = payload.com_m
        K[BIAS0 : BIAS0 + 6] = b
        K[DRIFT : DRIFT + 6] = drift_dir
        K[QUANTUM : QUANTUM + 6] = quantum
        K[INV_QUANTUM : INV_QUANTUM + 6] = 1.0 / np.where(quantum > 0, quantum, 1.0)
        K[RANGE : RANGE + 6] = [cfg.range_force_N] * 3 + [cfg.range_torque_Nm] * 3
        K[QUANTISED] = float(quantised)
        self.consts = K
        self.clock = np.zeros(N_STATE)
        self.noise = np.empty((0, 6))
        self.noise_i = 0
        self.reading = np.zeros(6)
        self.fresh = False

    def bias(self, t: float) -> np.ndarray:
        return self.bias0 + self.drift * t

    def noise_row(self) -> int:
        """Index of the next unused row of `self.noise` (a new block is drawn when used up)."""
        if self.noise_i >= len(self.noise):
            self.noise = self.rng.standard_normal((_BLOCK, 6)) * self.sigma
            self.noise_i = 0
        return self.noise_i

    def took(self, fresh: bool, reading: np.ndarray) -> None:
        """Book a call of `sense`: a fresh sample used one noise row and is the new reading."""
        self.fresh = fresh
        if fresh:
            self.noise_i += 1
            self.reading = reading
