"""Per-cycle watchdogs: force/torque caps, sensor staleness and trust, joint limits, tracking
error (joints and tool), loop stalls.

Each `check_*` returns the violation as (result code, reason) or None. It never raises: the
cycle turns a violation into an abort (safe retract: a real force above a cap) or a hold (the
sensor, the drives or the loop cannot be trusted). docs/safety.md says which and why.
"""

from __future__ import annotations

import math

import numpy as np

from .assembly import Result
from .config import SafetyConfig


class SafetyMonitor:
    def __init__(self, cfg: SafetyConfig, lower: np.ndarray, upper: np.ndarray, joint_names):
        self.cfg = cfg
        self.lower = np.asarray(lower) + cfg.joint_limit_margin_rad
        self.upper = np.asarray(upper) - cfg.joint_limit_margin_rad
        self.joint_names = list(joint_names)
        self._lo, self._hi = self.lower.tolist(), self.upper.tolist()
        self.last_fresh_t = 0.0

    def reset(self, t: float) -> None:
        self.last_fresh_t = t

    def check_sensor(self, t: float, fresh: bool) -> tuple[Result, str] | None:
        if fresh:
            self.last_fresh_t = t
            return None
        stale = t - self.last_fresh_t
        if stale > self.cfg.sensor_timeout_s:
            return Result.SENSOR_FAULT, (
                f"no fresh F/T sample for {stale * 1e3:.0f} ms "
                f"(limit {self.cfg.sensor_timeout_s * 1e3:.0f} ms)"
            )
        return None

    def check_reading(self, wrench: np.ndarray, raw: np.ndarray) -> tuple[Result, str] | None:
        """`wrench` computed from the raw reading `raw` holds a non-finite value: the sensor
        cannot be trusted (hold). One reduction: a nan or inf anywhere propagates to the sum."""
        if math.isfinite(float(wrench.sum())):
            return None
        return Result.SENSOR_FAULT, f"F/T reading not finite: {np.round(raw, 3).tolist()}"

    def check_gap(self, gap_s: float, limit_s: float | None = None) -> tuple[Result, str]:
        """gap_s [s] since the previous cycle, longer than limit_s (None: max_cycle_gap_s):
        the loop stalled. The caller compares (this is on the hot path only when it did)."""
        limit = self.cfg.max_cycle_gap_s if limit_s is None else limit_s
        return Result.LOOP_STALL, (
            f"control loop stalled: {gap_s * 1e3:.1f} ms since the previous cycle "
            f"(limit {limit * 1e3:g} ms); the drives held the last command meanwhile"
        )

    def check_tool(self, p_tool: np.ndarray, p_cmd: np.ndarray) -> tuple[Result, str] | None:
        """The tool at p_tool, commanded to p_cmd the cycle before (base frame [m])."""
        d = p_tool - p_cmd
        e = math.sqrt(float(d.dot(d)))
        limit = self.cfg.max_tool_error_m
        if e <= limit:
            return None
        return Result.TRACKING_ERROR, (
            f"tool {e * 1e3:.1f} mm from its command (limit {limit * 1e3:g} mm): "
            "a drive is not following"
        )

    def check_wrench(self, wrench: np.ndarray) -> tuple[Result, str] | None:
        w0, w1, w2, w3, w4, w5 = wrench.tolist() if isinstance(wrench, np.ndarray) else wrench
        f = math.sqrt(w0**2 + w1**2 + w2**2)
        tq = math.sqrt(w3**2 + w4**2 + w5**2)
        if f > self.cfg.max_force_N or not math.isfinite(f):
            return (
                Result.FORCE_LIMIT,
                f"|force| = {f:.1f} N above the cap {self.cfg.max_force_N:g} N",
            )
        if tq > self.cfg.max_torque_Nm or not math.isfinite(tq):
            return Result.FORCE_LIMIT, (
                f"|torque| = {tq:.2f} N*m above the cap {self.cfg.max_torque_Nm:g} N*m"
            )
        return None

    def check_joints(self, q: np.ndarray, skip_last: bool = False) -> tuple[Result, str] | None:
        # plain floats: six comparisons are cheaper than numpy's reductions on this path
        values = q.tolist()
        if skip_last:
            values.pop()  # and zip stops one joint short of the limits
        for i, (v, lo, hi) in enumerate(zip(values, self._lo, self._hi, strict=False)):
            if not lo <= v <= hi:
                return Result.JOINT_LIMIT, (
                    f"joint {self.joint_names[i]} at {v:+.3f} rad is within "
                    f"{self.cfg.joint_limit_margin_rad:g} rad of its limit"
                )
        return None

    def check_tracking(self, q: np.ndarray, q_cmd_prev: np.ndarray) -> tuple[Result, str] | None:
        limit = self.cfg.max_tracking_error_rad
        for i, error in enumerate((q - q_cmd_prev).tolist()):
            if abs(error) > limit:
                return Result.TRACKING_ERROR, (
                    f"joint {self.joint_names[i]} is {abs(error):.3f} rad from its command "
                    f"(limit {limit:g} rad): drive not following"
                )
        return None
