"""Six-axis F/T sensor model (ATI Axia80-like): what the sensor reports, in its ATI load
convention (docs/conventions.md): weight of the tool + reaction of the environment + bias
(with slow drift) + white noise, quantised, saturated, sampled at its own rate and held."""

from __future__ import annotations

import numpy as np

from controller.gravity import PayloadParams, gravity_load

from .config import SensorConfig

_BLOCK = 4096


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
        self.quantum = np.array([cfg.quantum_force_N] * 3 + [cfg.quantum_torque_Nm] * 3)
        self.range = np.array([cfg.range_force_N] * 3 + [cfg.range_torque_Nm] * 3)
        self._neg_range = -self.range
        self._quantised = bool((self.quantum > 0).all())
        self._inv_quantum = 1.0 / np.where(self.quantum > 0, self.quantum, 1.0)
        self.period = 1.0 / cfg.rate_hz
        self._next_sample_t = 0.0
        self._noise = np.empty((0, 6))
        self._i = 0
        self.reading = np.zeros(6)
        self.fresh = False

    def bias(self, t: float) -> np.ndarray:
        return self.bias0 + self.drift * t

    def _next_noise(self) -> np.ndarray:
        if self._i >= len(self._noise):
            self._noise = self.rng.standard_normal((_BLOCK, 6)) * self.sigma
            self._i = 0
        n = self._noise[self._i]
        self._i += 1
        return n

    def sample(self, t: float, rot_base_sensor: np.ndarray, reaction_sensor: np.ndarray) -> None:
        """Update the held reading if a sample is due at robot time t.

        reaction_sensor: wrench the environment exerts on the tool, in the sensor frame about its
        origin [N, N*m].
        """
        if t + 1e-12 < self._next_sample_t:
            self.fresh = False
            return
        self._next_sample_t += self.period
        if self._next_sample_t < t:  # the loop is slower than the sensor: resynchronise
            self._next_sample_t = t + self.period
        raw = gravity_load(rot_base_sensor, self.payload)  # a new array: updated in place
        raw += reaction_sensor
        raw += self.bias0
        raw += self.drift * t
        raw += self._next_noise()
        if self._quantised:
            raw *= self._inv_quantum
            np.rint(raw, out=raw)  # = np.round: halves to even
            raw *= self.quantum
        np.maximum(raw, self._neg_range, out=raw)
        np.minimum(raw, self.range, out=raw)
        self.reading = raw
        self.fresh = True
