"""First-order low-pass filter for wrenches (the paper smooths its F/T data with one)."""

from __future__ import annotations

import math

import numpy as np

from controller.errors import ConfigError


class LowPass:
    """y += alpha (x - y) per sample, alpha = 1 - exp(-2 pi fc dt).

    This alpha is the exact discretisation of the continuous filter tau dy/dt = x - y,
    tau = 1 / (2 pi fc), for an input held over each period: the step response at the samples
    is 1 - exp(-n dt / tau), the DC gain is 1, and alpha stays in (0, 1) for every fc, unlike
    the small-dt approximation alpha = dt / tau.

    Until the first sample (or after ``reset()`` without a value) the filter is empty and the
    first sample passes through, so a wrench that starts away from zero gives no start transient.
    """

    def __init__(self, cutoff_hz: float, dt: float, size: int = 6) -> None:
        """cutoff_hz: corner frequency fc [Hz], 0 < fc < 1 / (2 dt). dt: sample period [s]."""
        if not (math.isfinite(dt) and dt > 0.0):
            raise ConfigError(f"dt = {dt} s: the sample period must be finite and > 0")
        if size < 1:
            raise ConfigError(f"size = {size}: must be >= 1")
        self.dt = float(dt)
        self.size = int(size)
        self.set_cutoff(cutoff_hz)
        self._y: np.ndarray | None = None

    @property
    def cutoff_hz(self) -> float:
        return self._fc

    @property
    def alpha(self) -> float:
        return self._alpha

    @property
    def tau(self) -> float:
        """Time constant 1 / (2 pi fc) [s]."""
        return 1.0 / (2.0 * math.pi * self._fc)

    @property
    def value(self) -> np.ndarray | None:
        """The last output, or None while empty."""
        return self._y

    def set_cutoff(self, cutoff_hz: float) -> None:
        """Change fc [Hz], keeping the state."""
        nyquist = 0.5 / self.dt
        if not (math.isfinite(cutoff_hz) and 0.0 < cutoff_hz < nyquist):
            raise ConfigError(
                f"cutoff_hz = {cutoff_hz} Hz is out of range at dt = {self.dt:g} s: "
                f"need 0 < cutoff_hz < {nyquist:g} Hz (the Nyquist frequency 1 / (2 dt))"
            )
        self._fc = float(cutoff_hz)
        self._alpha = -math.expm1(-2.0 * math.pi * self._fc * self.dt)

    def reset(self, x0: np.ndarray | None = None) -> None:
        """Set the output to x0 (size,), or empty the filter so the next sample passes through."""
        if x0 is None:
            self._y = None
            return
        y = np.array(x0, dtype=float).reshape(-1)
        if y.shape != (self.size,):
            raise ConfigError(f"reset value has {y.size} values, the filter has {self.size}")
        self._y = y

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Filter one sample x (size,); returns a new array (earlier outputs are not changed)."""
        y = self._y
        y = np.array(x, dtype=float) if y is None else y + self._alpha * (x - y)
        self._y = y
        return y
