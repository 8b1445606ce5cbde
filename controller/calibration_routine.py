"""The calibration motion: visit well-spread wrist poses, average the raw reading at each, then
identify the payload by least squares (controller.calibration) and go back to the start.

Pure: `update` takes the measured joints and the raw reading and returns the joint command.
"""

from __future__ import annotations

import enum

import numpy as np

from .calibration import CalibrationResult, identify_lstsq
from .config import CalibrationRoutineConfig
from .errors import CalibrationError


class CalStep(enum.Enum):
    MOVE = "move"
    SETTLE = "settle"
    AVERAGE = "average"
    RETURN = "return"
    DONE = "done"
    FAILED = "failed"


class CalibrationRoutine:
    def __init__(self, poses: np.ndarray, cfg: CalibrationRoutineConfig):
        self.poses = np.asarray(poses, dtype=float)
        if self.poses.ndim != 2 or len(self.poses) < 3:
            raise CalibrationError(f"need at least 3 calibration poses, got {len(self.poses)}")
        self.cfg = cfg
        self.result: CalibrationResult | None = None
        self.error = ""

    def start(self, t: float, q: np.ndarray, q_return: np.ndarray | None = None) -> None:
        """Begin at joint positions q; the routine ends at q_return (default: q)."""
        self.q_home = np.array(q if q_return is None else q_return, dtype=float)
        self.index = 0
        self.rots: list[np.ndarray] = []
        self.means: list[np.ndarray] = []
        self._begin_move(t, q, self.poses[0], CalStep.MOVE)

    @property
    def finished(self) -> bool:
        return self.step in (CalStep.DONE, CalStep.FAILED)

    @property
    def progress(self) -> float:
        return min(1.0, len(self.means) / len(self.poses))

    def _begin_move(self, t: float, q_from: np.ndarray, q_to: np.ndarray, step: CalStep) -> None:
        self.step = step
        self.t0 = t
        self.q_from = np.array(q_from, dtype=float)
        self.q_to = np.array(q_to, dtype=float)
        dist = float(np.max(np.abs(self.q_to - self.q_from)))
        self.duration = max(0.3, 1.5 * dist / self.cfg.joint_speed_rad_s)

    def update(
        self, t: float, q: np.ndarray, raw: np.ndarray, rot_base_sensor: np.ndarray, fresh: bool
    ) -> np.ndarray:
        elapsed = t - self.t0
        if self.step in (CalStep.MOVE, CalStep.RETURN):
            u = min(elapsed / self.duration, 1.0)
            s = u * u * (3 - 2 * u)
            q_cmd = self.q_from + s * (self.q_to - self.q_from)
            if u >= 1.0:
                if self.step == CalStep.RETURN:
                    self.step = CalStep.DONE if self.result is not None else CalStep.FAILED
                else:
                    self.step, self.t0 = CalStep.SETTLE, t
            return q_cmd
        if self.step == CalStep.SETTLE:
            if elapsed >= self.cfg.settle_s:
                self.step, self.t0 = CalStep.AVERAGE, t
                self._sum, self._n, self._rot = np.zeros(6), 0, rot_base_sensor.copy()
            return self.q_to
        if self.step == CalStep.AVERAGE:
            if fresh:
                self._sum += raw
                self._n += 1
            if elapsed >= self.cfg.average_s and self._n > 0:
                self.rots.append(self._rot)
                self.means.append(self._sum / self._n)
                self.index += 1
                if self.index < len(self.poses):
                    self._begin_move(t, self.q_to, self.poses[self.index], CalStep.MOVE)
                else:
                    self._identify()
                    self._begin_move(t, self.q_to, self.q_home, CalStep.RETURN)
                return self.q_from  # the move starts here: never the next pose's target at once
            return self.q_to
        return self.q_to

    def _identify(self) -> None:
        try:
            self.result = identify_lstsq(
                np.array(self.rots),
                np.array(self.means),
                estimate_gravity_dir=self.cfg.estimate_gravity_dir,
            )
        except CalibrationError as exc:
            self.error = str(exc)
