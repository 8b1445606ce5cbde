"""Per-cycle watchdogs: force/torque caps, sensor staleness and trust, joint limits, tracking
error (joints and tool), loop stalls, the workspace box; and the joint speed limit on the command.

Each `check_*` returns the violation as (result code, reason) or None. None of them raises: the
cycle turns a violation into an abort (safe retract: a real force above a cap, the workspace
box) or a hold (the sensor, the drives or the loop cannot be trusted). docs/safety.md says which
and why.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from .assembly import Result
from .config import SafetyConfig

# robot time is a sum of float periods: this slack keeps "exactly at the timeout" inside it
_TIME_SLACK_S = 1e-9


class SafetyMonitor:
    def __init__(
        self,
        cfg: SafetyConfig,
        lower: np.ndarray,
        upper: np.ndarray,
        joint_names,
        max_joint_step: np.ndarray | None = None,
    ):
        """lower, upper: joint limits [rad]; max_joint_step: the largest change of each joint's
        command in one cycle [rad] (velocity limit * dt; None, <= 0 or inf: no limit)."""
        self.cfg = cfg
        self.lower = np.asarray(lower) + cfg.joint_limit_margin_rad
        self.upper = np.asarray(upper) - cfg.joint_limit_margin_rad
        self.joint_names = list(joint_names)
        self._lo, self._hi = self.lower.tolist(), self.upper.tolist()
        self.last_fresh_t = 0.0
        self._cos_max_tool_angle = math.cos(cfg.max_tool_error_rad)
        steps = [math.inf] * len(self.joint_names) if max_joint_step is None else max_joint_step
        self._step_max = [s if s > 0.0 and math.isfinite(s) else math.inf for s in list(steps)]
        self.box_lo: list[float] | None = None  # the workspace box [m], base frame
        self.box_hi: list[float] | None = None

    def reset(self, t: float) -> None:
        self.last_fresh_t = t

    def check_sensor(self, t: float, fresh: bool) -> tuple[Result, str] | None:
        if fresh:
            self.last_fresh_t = t
            return None
        stale = t - self.last_fresh_t
        if not stale <= self.cfg.sensor_timeout_s + _TIME_SLACK_S:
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

    def check_tool(
        self, p_tool: np.ndarray, p_cmd: np.ndarray, R_tool: np.ndarray, R_cmd: np.ndarray
    ) -> tuple[Result, str] | None:
        """The tool at (p_tool, R_tool), commanded to (p_cmd, R_cmd) the cycle before (base
        frame [m], rotation matrices). Both the distance and the angle count: a lagging wrist
        roll turns the tool about its own axis and moves no point of it."""
        d = p_tool - p_cmd
        e = math.sqrt(float(d.dot(d)))
        limit = self.cfg.max_tool_error_m
        if e > limit:
            return Result.TRACKING_ERROR, (
                f"tool {e * 1e3:.1f} mm from its command (limit {limit * 1e3:g} mm): "
                "a drive is not following"
            )
        # the angle of R_cmd^T R_tool from its trace, cos(angle) = (tr - 1) / 2: a comparison
        # of cosines needs no log map on the nominal path
        cos_angle = 0.5 * (float(np.vdot(R_cmd, R_tool)) - 1.0)
        if cos_angle >= self._cos_max_tool_angle:
            return None
        angle = float(np.linalg.norm(pin.log3(R_cmd.T @ R_tool)))
        return Result.TRACKING_ERROR, (
            f"tool turned {math.degrees(angle):.2f} deg from its command (limit "
            f"{math.degrees(self.cfg.max_tool_error_rad):.2g} deg): a drive is not following"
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
            if not abs(error) <= limit:  # NaN too
                return Result.TRACKING_ERROR, (
                    f"joint {self.joint_names[i]} is {abs(error):.3f} rad from its command "
                    f"(limit {limit:g} rad): drive not following"
                )
        return None

    # ---- the workspace box --------------------------------------------------------------------
    def set_workspace(self, p_start: np.ndarray, p_hole: np.ndarray) -> None:
        """The box of a run: around the tool's start position and the nominal hole (base frame
        [m]), grown by cfg.workspace_margin_m on every side."""
        margin = self.cfg.workspace_margin_m
        a, b = np.asarray(p_start, dtype=float), np.asarray(p_hole, dtype=float)
        self.box_lo = (np.minimum(a, b) - margin).tolist()
        self.box_hi = (np.maximum(a, b) + margin).tolist()

    def check_workspace(self, p: np.ndarray) -> tuple[Result, str] | None:
        """p: the commanded tool position, base frame [m]. None inside the box (or no box)."""
        if self.box_lo is None or self.box_hi is None:
            return None
        values = p.tolist()
        for v, lo, hi in zip(values, self.box_lo, self.box_hi, strict=True):
            if not lo <= v <= hi:  # NaN too
                where = ", ".join(f"{c:.3f}" for c in values)
                pairs = zip(self.box_lo, self.box_hi, strict=True)
                box = ", ".join(f"{lo:.3f}..{hi:.3f}" for lo, hi in pairs)
                return Result.WORKSPACE_LIMIT, (
                    f"commanded tool position ({where}) m is outside the workspace box "
                    f"({box}) m: start and nominal hole grown by "
                    f"{self.cfg.workspace_margin_m:g} m"
                )
        return None

    # ---- the joint speed limit ----------------------------------------------------------------
    def limit_joint_step(self, q_cmd: np.ndarray, q_prev: np.ndarray) -> np.ndarray:
        """q_cmd, scaled back towards q_prev along the same direction so that no joint moves more
        than its largest step in this cycle (q_cmd itself when within)."""
        step = q_cmd - q_prev
        ratio = max(abs(s) / m for s, m in zip(step.tolist(), self._step_max, strict=True))
        if ratio > 1.0:
            return q_prev + step / ratio
        return q_cmd
