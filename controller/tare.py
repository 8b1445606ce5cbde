"""Re-estimating the sensor bias in free space before contact (a tare), keeping the identified
payload.

F/T sensors drift with temperature and time (Axia80: mN/s), and ATI's bias command, UR's
zero_ftsensor and Flexiv's ZeroFTSensor (0.2 s of readings) zero the reading before a force
task. Zeroing the raw reading would also absorb the tool's weight at that pose; here only the
bias moves: the mean of (raw - predicted weight load - current bias) over readings taken while
holding still becomes the bias correction, so the compensation stays right at other poses.
"""

from __future__ import annotations

import numpy as np

from .gravity import PayloadParams, compensate


class Tare:
    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.n = 0
        self._sum = np.zeros(6)

    def add(self, raw: np.ndarray, rot_base_sensor: np.ndarray, payload: PayloadParams) -> None:
        """One fresh raw reading [N, N*m] (sensor frame) taken in free space; a reading that
        is not finite tells nothing of the bias and is left out (the cycle's caps abort on it)."""
        if not np.isfinite(raw).all():
            return
        # compensate() is -(raw - bias - weight load): the bias error with its sign flipped
        self._sum -= compensate(raw, rot_base_sensor, payload)
        self.n += 1

    def correction(self) -> np.ndarray:
        """Mean bias error over the readings so far (6,) [N, N*m]; zeros if there were none."""
        return self._sum / self.n if self.n else np.zeros(6)

    def apply(self, payload: PayloadParams) -> PayloadParams:
        """The payload with its bias corrected by `correction()`."""
        c = self.correction()
        return PayloadParams(
            payload.mass_kg,
            payload.com_m,
            payload.force_bias_N + c[:3],
            payload.torque_bias_Nm + c[3:],
            payload.gravity_dir_base,
        )
