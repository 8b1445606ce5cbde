"""The assembly state machine: approach -> contact -> search -> hole_found -> screw_in ->
end_of_screwing -> screw_out -> retract -> done.

Pure: each cycle it takes the measured tool pose and the compensated, filtered wrench (tool
frame, applied convention) and returns what the admittance loop should do this cycle: a
reference pose, a mode per axis and a desired wrench. It never throws in `update`; a failure
sets a result code and leads to a safe retract (unscrewing first when the bolt is in the thread).

Axis modes (control = tool frame):
- POSITION: not selected, the arm follows the reference stiffly;
- SPRING:   admittance with the configured stiffness (compliant about the reference);
- FORCE:    admittance with zero stiffness: the axis moves until the measured wrench equals the
            desired one (force / torque control, the paper's "virtual force").

The *task frame* is frozen at contact: origin at the tip where it touched the plate, axes of the
reference orientation, so its z points into the hole. Axial travel `s` is the tip's z in it.

Besides the pose, modes and wrench, the output asks for two things the cycle carries out: a
*tare* (the approach ends holding still in free space; the cycle re-estimates the sensor bias
from those readings, controller/tare.py) and an *inertia scale* per axis (mass and damping
multipliers): the contact is sought at a capped speed, the contact stiffness is estimated on
touch-down, and a stiff contact scales the z mass and damping for the rest of the assembly
(and slows the spiral) so that the force loop keeps the gain it was tuned with.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .config import ControllerConfig
from .spiral import ArchimedeanSpiral, ConstantSpeedSpiral, Spiral, check_pitch

TWO_PI = 2 * math.pi


class Phase(enum.StrEnum):
    IDLE = "idle"
    APPROACH = "approach"
    CONTACT = "contact"
    SEARCH = "search"
    HOLE_FOUND = "hole_found"
    SCREW_IN = "screw_in"
    END_OF_SCREWING = "end_of_screwing"
    SCREW_OUT = "screw_out"
    RETRACT = "retract"
    DONE = "done"


PHASE_CODES = {p: i for i, p in enumerate(Phase)}


class Result(enum.StrEnum):
    NONE = ""
    OK = "ok"
    HOLE_NOT_FOUND = "hole_not_found"
    CROSS_THREAD = "cross_thread"
    JAM = "jam"
    FORCE_LIMIT = "force_limit"
    TIMEOUT = "timeout"
    JOINT_LIMIT = "joint_limit"
    SENSOR_FAULT = "sensor_fault"
    TRACKING_ERROR = "tracking_error"
    STOPPED = "stopped"


POSITION, SPRING, FORCE = 0, 1, 2
_ALL_POSITION = (POSITION,) * 6
_SEEK = (SPRING, SPRING, FORCE, SPRING, SPRING, SPRING)
_CENTRE = (FORCE, FORCE, FORCE, SPRING, SPRING, SPRING)
_SCREW = (FORCE,) * 6
_RETRACT = (FORCE, FORCE, POSITION, FORCE, FORCE, SPRING)
THREADED = (Phase.SCREW_IN, Phase.END_OF_SCREWING)
_TURNING = (Phase.SCREW_IN, Phase.END_OF_SCREWING, Phase.SCREW_OUT)


_UNIT_SCALE = (1.0,) * 6


@dataclass
class PhaseOutput:
    oMref: pin.SE3
    modes: tuple[int, ...] = _ALL_POSITION
    wrench_desired: np.ndarray = field(default_factory=lambda: np.zeros(6))
    # mass and damping multipliers per axis (same factor on both: the discrete stability,
    # which depends on dt*B/M and dt^2*K/M, is unchanged when K = 0)
    inertia_scale: tuple[float, ...] = _UNIT_SCALE
    # holding still in free space: the cycle averages the readings to re-estimate the bias
    tare: bool = False


@dataclass
class PhaseRecord:
    name: str
    t_start: float
    t_end: float | None = None


def _z_scale(s: float) -> tuple[float, ...]:
    """Inertia scale that multiplies only the z mass and damping."""
    return (1.0, 1.0, s, 1.0, 1.0, 1.0)


def _smoothstep(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u * u * (3 - 2 * u)


class AssemblyStateMachine:
    def __init__(
        self, cfg: ControllerConfig, oMhole_nominal: pin.SE3, wrist_limits: tuple[float, float]
    ):
        self.cfg = cfg
        self.oMhole = oMhole_nominal
        self.wrist_lower, self.wrist_upper = wrist_limits
        s = cfg.search
        self.spiral: Spiral
        if s.spiral == "constant_speed":
            self.spiral = ConstantSpeedSpiral(s.pitch_m, s.path_speed_mps)
        else:
            v = s.pitch_m * s.angular_speed_rad_s / TWO_PI
            self.spiral = ArchimedeanSpiral(v, s.angular_speed_rad_s)
        check_pitch(self.spiral, s.capture_radius_m)
        self.phase = Phase.IDLE
        self.result = Result.NONE
        self.reason = ""
        self.history: list[PhaseRecord] = []
        self.out = PhaseOutput(pin.SE3.Identity())
        self.metrics: dict[str, float] = {}
        self.turned = 0.0
        self.oMtask = None
        self.located_hole_task: tuple[float, float] | None = None
        self.omega_z = 0.0
        self._tool_prev: pin.SE3 | None = None  # last cycle's oMtool while turning
        self._since: dict[str, float] = {}  # when each named hold condition became true
        self._s_seat: float | None = None  # axial position where screw_in began [m]
        self.z_scale = 1.0
        self._wrench_raw = np.zeros(6)

    # ---- public ----------------------------------------------------------------------------
    @property
    def finished(self) -> bool:
        return self.phase == Phase.DONE

    @property
    def success(self) -> bool:
        return self.result == Result.OK

    def start(self, t: float, oMtool: pin.SE3) -> None:
        self.result, self.reason = Result.NONE, ""
        self.history.clear()
        self.metrics = {
            "search_time_s": float("nan"),
            "turns": 0.0,
            "spiral_radius_m": 0.0,
            "contact_stiffness_N_m": float("nan"),
        }
        self.z_scale = 1.0  # z mass and damping scale for the estimated contact stiffness
        self.oMtask = None
        self.located_hole_task = None
        self.turned = 0.0
        self._max_turned = 0.0
        self._enter(Phase.APPROACH, t, oMtool)

    def abort(self, t: float, result: Result, reason: str, oMcmd: pin.SE3) -> None:
        """Fail with `result`; the bolt is backed out of the thread first, then retracted."""
        if self.phase in (Phase.DONE, Phase.IDLE):
            return
        if self.result == Result.NONE:
            self.result, self.reason = result, reason
        if self.phase in THREADED and abs(self.turned) > 0.05:
            self._enter(Phase.SCREW_OUT, t, oMcmd)
        elif self.phase != Phase.RETRACT:
            self._enter(Phase.RETRACT, t, oMcmd)
        else:  # already retracting: stop where we are
            self._enter(Phase.DONE, t, oMcmd)

    def hold(self, t: float, result: Result, reason: str, oMcmd: pin.SE3) -> None:
        """Fail and hold in place (no retract): the sensor or the drives cannot be trusted."""
        if self.phase in (Phase.DONE, Phase.IDLE):
            return
        if self.result == Result.NONE:
            self.result, self.reason = result, reason
        self._enter(Phase.DONE, t, oMcmd)

    def stop(self, t: float, oMcmd: pin.SE3) -> None:
        if self.phase not in (Phase.DONE, Phase.IDLE):
            self.result, self.reason = Result.STOPPED, "stopped by the operator"
            self._enter(Phase.DONE, t, oMcmd)

    @property
    def oMtask(self) -> pin.SE3 | None:
        """The task frame (None before contact). Replace it, do not modify it in place: its
        origin and axes are kept as plain floats for the per-cycle arithmetic."""
        return self._oMtask

    @oMtask.setter
    def oMtask(self, oMtask: pin.SE3 | None) -> None:
        self._oMtask = oMtask
        if oMtask is not None:
            self._task_origin = oMtask.translation.tolist()
            self._task_axes = oMtask.rotation.T.tolist()  # rows: task x, y, z in base axes

    def axial(self, oMtool: pin.SE3) -> float:
        """Tip travel along the task z (into the hole) since contact [m]."""
        if self._oMtask is None:
            return 0.0
        return self._along(2, oMtool)

    def task_xy(self, oMtool: pin.SE3) -> tuple[float, float]:
        if self._oMtask is None:
            return 0.0, 0.0
        return self._along(0, oMtool), self._along(1, oMtool)

    def _along(self, axis: int, oMtool: pin.SE3) -> float:
        """Tip position relative to the task origin, along task axis `axis` [m]."""
        (px, py, pz), (ox, oy, oz) = oMtool.translation.tolist(), self._task_origin
        ax, ay, az = self._task_axes[axis]
        return ax * (px - ox) + ay * (py - oy) + az * (pz - oz)

    def update(
        self,
        t: float,
        oMtool: pin.SE3,
        oMcmd: pin.SE3,
        wrench: np.ndarray,
        q: np.ndarray,
        wrench_raw: np.ndarray | None = None,
    ) -> PhaseOutput:
        """One cycle. wrench: compensated, filtered, tool frame, applied convention. wrench_raw:
        the same before the filter (the touch-down stiffness estimate needs it unlagged; the
        filtered one is used when not given)."""
        self._wrench_raw = wrench if wrench_raw is None else wrench_raw
        if self.phase in _TURNING:
            prev = oMtool if self._tool_prev is None else self._tool_prev
            # rotation since the last cycle, in tool axes: prev.rotation^T @ oMtool.rotation
            self.omega_z = pin.log3(prev.actInv(oMtool).rotation).tolist()[2] / self.cfg.dt
            self._tool_prev = oMtool
            self.turned += self.omega_z * self.cfg.dt
            if self.turned > self._max_turned:
                self._max_turned = self.turned
                self.metrics["turns"] = self.turned / TWO_PI
        elapsed = t - self.t_phase
        if self._timeout is not None and elapsed > self._timeout:
            self.abort(
                t, Result.TIMEOUT, f"{self.phase.value} took longer than {self._timeout:g} s", oMcmd
            )
            return self.out
        # the handlers index single components: plain floats are cheaper than numpy scalars
        self._handler(t, elapsed, oMtool, oMcmd, wrench.tolist(), q)
        return self.out

    # ---- transitions -----------------------------------------------------------------------
    def _enter(self, phase: Phase, t: float, oMcmd: pin.SE3) -> None:
        if self.history and self.history[-1].t_end is None:
            self.history[-1].t_end = t
        self.history.append(PhaseRecord(phase.value, t))
        if phase == Phase.DONE:
            self.history[-1].t_end = t
            if self.result == Result.NONE:
                self.result = Result.OK
        self.phase = phase
        self.t_phase = t
        self._handler = getattr(self, "_" + phase.value)
        self._timeout = getattr(self.cfg.timeouts, phase.value + "_s", None)
        self._tool_prev = None
        self.out = PhaseOutput(oMcmd.copy())
        self._since.clear()
        getattr(self, "_enter_" + phase.value, lambda t, oMcmd: None)(t, oMcmd)

    def _wrench(self, fz: float = 0.0, tz: float = 0.0) -> np.ndarray:
        w = np.zeros(6)
        w[2], w[5] = fz, tz
        return w

    def _held(self, condition: bool, t: float, hold_s: float, name: str = "hold") -> bool:
        """True once `condition` has held continuously for hold_s; `name` keeps independent
        timers apart within one phase."""
        if not condition:
            self._since.pop(name, None)
            return False
        return t - self._since.setdefault(name, t) >= hold_s

    # ---- approach: position move to the standoff above the nominal hole ---------------------
    def _enter_approach(self, t, oMcmd):
        n = self.oMhole.rotation[:, 2]
        z_tool = -n
        x0 = oMcmd.rotation[:, 0]
        x_tool = x0 - (x0 @ z_tool) * z_tool
        if np.linalg.norm(x_tool) < 1e-6:
            x_tool = np.cross(oMcmd.rotation[:, 1], z_tool)
        x_tool /= np.linalg.norm(x_tool)
        rot_goal = np.column_stack([x_tool, np.cross(z_tool, x_tool), z_tool])
        p_goal = self.oMhole.translation + n * self.cfg.task.standoff_m
        self._start = oMcmd.copy()
        self._goal = pin.SE3(rot_goal, p_goal)
        self._dlog = pin.log3(self._start.rotation.T @ rot_goal)
        dist = float(np.linalg.norm(p_goal - oMcmd.translation))
        ang = float(np.linalg.norm(self._dlog))
        self._duration = max(0.5, 1.5 * dist / self.cfg.task.approach_speed_mps, 1.5 * ang / 0.5)

    def _approach(self, t, elapsed, oMtool, oMcmd, wrench, q):
        u = _smoothstep(elapsed / self._duration)
        self.out.oMref = pin.SE3(
            self._start.rotation @ pin.exp3(self._dlog * u),
            self._start.translation + u * (self._goal.translation - self._start.translation),
        )
        hold = self.cfg.task.tare_s
        self.out.tare = hold > 0.0 and elapsed > self._duration + 0.05  # settled at the goal
        if math.hypot(wrench[0], wrench[1], wrench[2]) > 2 * self.cfg.gains.desired_wrench[2] + 5.0:
            self.abort(t, Result.FORCE_LIMIT, "unexpected contact during the approach", oMcmd)
        elif elapsed > self._duration + 0.05 + hold:
            self._enter(Phase.CONTACT, t, self._goal)

    # ---- contact: seek the contact force along tool z --------------------------------------
    def _enter_contact(self, t, oMcmd):
        c = self.cfg.contact
        fz_goal = self.cfg.gains.desired_wrench[2]
        self.out.modes = _SEEK
        self.out.wrench_desired = self._wrench(fz=fz_goal)
        self._contact_start = oMcmd.translation.tolist()
        self._contact_axis = oMcmd.rotation[:, 2].tolist()  # tool z: towards the plate
        # guarded seek: free-space speed = fz_goal / B_z, capped at seek_speed_mps
        seek = fz_goal / (c.seek_speed_mps * self.cfg.gains.damping[2])
        self.out.inertia_scale = _z_scale(min(max(seek, 1.0), c.max_stiffness_scale))
        self._first_contact: tuple[float, float] | None = None  # (travel, fz) in contact

    def _contact(self, t, elapsed, oMtool, oMcmd, wrench, q):
        c = self.cfg.contact
        fz_goal = self.cfg.gains.desired_wrench[2]
        if math.isnan(self.metrics["contact_stiffness_N_m"]):
            self._estimate_stiffness(oMtool, fz_goal)
        if self._held(wrench[2] >= c.detect_fraction * fz_goal, t, c.hold_s):
            self.oMtask = pin.SE3(self.out.oMref.rotation, oMtool.translation.copy())
            self._enter(Phase.SEARCH, t, oMcmd)
        elif math.dist(oMcmd.translation.tolist(), self._contact_start) > c.max_travel_m:
            self.abort(t, Result.TIMEOUT, f"no contact within {c.max_travel_m * 1e3:g} mm", oMcmd)

    def _screw_inertia(self) -> tuple[float, ...]:
        """Screwing: x/y/rx/ry slowed by compliance_slowdown, z by the contact stiffness."""
        k = self.cfg.screw.compliance_slowdown
        return (k, k, self.z_scale, k, k, 1.0)

    def _estimate_stiffness(self, oMtool: pin.SE3, fz_goal: float) -> None:
        """Contact stiffness from two samples of the unfiltered force in contact (above 10 % of
        the contact force) at least 2 um of travel apart: k = df / dx, with no need to know
        where the touch happened. Then z mass and damping are scaled by stiffness /
        design_stiffness (>= 1) for the rest of the assembly, so that the force loop gain k / B
        stays where the base gains were tuned."""
        c = self.cfg.contact
        f = float(self._wrench_raw[2])
        if f < 0.1 * fz_goal:
            return
        p, o, a = oMtool.translation.tolist(), self._contact_start, self._contact_axis
        travel = a[0] * (p[0] - o[0]) + a[1] * (p[1] - o[1]) + a[2] * (p[2] - o[2])
        if self._first_contact is None:
            self._first_contact = (travel, f)
            return
        x1, f1 = self._first_contact
        if abs(travel - x1) < 2e-6:
            return
        k = (f - f1) / (travel - x1)
        if k <= 0.0:  # noise or a bounce between the samples: start again from this one
            self._first_contact = (travel, f)
            return
        self.metrics["contact_stiffness_N_m"] = k
        self.z_scale = min(max(k / c.design_stiffness_N_m, 1.0), c.max_stiffness_scale)
        self.out.inertia_scale = _z_scale(self.z_scale)

    # ---- search: spiral in the task plane, keep fz; a held drop in z is the hole -----------
    def _enter_search(self, t, oMcmd):
        self.out.modes = _SEEK
        self.out.inertia_scale = _z_scale(self.z_scale)
        self.out.wrench_desired = self._wrench(fz=self.cfg.gains.desired_wrench[2])
        self.out.oMref = self.oMtask.copy()
        self._tau = 0.0  # spiral time; stops while a drop is being confirmed
        # a stiff contact slows the z loop (z_scale): the spiral slows so that z can follow
        self._spiral_rate = self.z_scale ** -self.cfg.search.stiffness_slowdown_exponent
        self._t_last = t
        self._search_t0 = t
        self._s_top = 0.0  # highest tip position seen (axial, m): the plate level
        self._backwards = self._went_back = False

    def _search(self, t, elapsed, oMtool, oMcmd, wrench, q):
        """The drop is measured from the highest point seen, not from the contact point: if
        the bolt touched down inside the countersink, it climbs onto the plate as the spiral
        moves out; that climb says the hole was at the start, so the spiral runs back."""
        s = self.cfg.search
        axial = self.axial(oMtool)
        if axial < self._s_top:
            self._s_top = axial
        drop = axial - self._s_top
        if not self._went_back and -self._s_top > s.drop_m:
            self._backwards = self._went_back = True  # touched down in the hole: go back
        dt = (t - self._t_last) * self._spiral_rate
        self._t_last = t
        if drop <= s.drop_m:  # the spiral waits while a drop is being confirmed
            self._tau += -dt if self._backwards else dt
            if self._tau < 0.0:
                self._tau, self._backwards = 0.0, False
        if self._held(drop > s.drop_m, t, s.hold_s):
            self.metrics["search_time_s"] = t - self._search_t0
            self.located_hole_task = self.task_xy(oMtool)
            self._enter(Phase.HOLE_FOUND, t, oMcmd)
            return
        x, y = self.spiral.position(self._tau)
        r = math.hypot(x, y)
        self.metrics["spiral_radius_m"] = r
        if r > s.max_radius_m:
            self.abort(
                t, Result.HOLE_NOT_FOUND, f"no hole within {s.max_radius_m * 1e3:g} mm", oMcmd
            )
            return
        if math.hypot(wrench[0], wrench[1]) > s.lateral_force_cap_N:
            self.abort(t, Result.FORCE_LIMIT, "lateral force cap exceeded during the search", oMcmd)
            return
        # the spiral point (x, y, 0) of the task plane, in base coordinates
        self.out.oMref.translation = self._oMtask.act(np.array([x, y, 0.0]))

    # ---- hole found: X/Y free so the chamfer centres the bolt; wait until it is seated -----
    def _enter_hole_found(self, t, oMcmd):
        self.out.modes = _CENTRE
        self.out.inertia_scale = _z_scale(self.z_scale)
        self.out.wrench_desired = self._wrench(fz=self.cfg.gains.desired_wrench[2])
        self._s_prev = None
        self._speed_f = 1.0

    def _hole_found(self, t, elapsed, oMtool, oMcmd, wrench, q):
        h = self.cfg.hole_found
        s = self.axial(oMtool)
        speed = 0.0 if self._s_prev is None else abs(s - self._s_prev) / self.cfg.dt
        self._s_prev = s
        self._speed_f = 0.98 * self._speed_f + 0.02 * speed
        if self._held(self._speed_f < h.settle_speed_mps and elapsed > 0.1, t, h.settle_s):
            self._enter(Phase.SCREW_IN, t, oMcmd)

    # ---- screw in: push and turn, everything else compliant; judge progress per turn -------
    def _enter_screw_in(self, t, oMcmd):
        w = np.asarray(self.cfg.gains.desired_wrench, dtype=float)
        self.out.modes = _SCREW
        self.out.inertia_scale = self._screw_inertia()
        self.out.wrench_desired = w.copy()
        self.turned = 0.0
        self._s_seat = None
        self._next_check = self.cfg.screw.progress_check_rad
        self.end_reason = ""

    def _screw_in(self, t, elapsed, oMtool, oMcmd, wrench, q):
        sc = self.cfg.screw
        s = self.axial(oMtool)
        if self._s_seat is None:
            self._s_seat = s
        if self.turned >= self._next_check:
            self._next_check += sc.progress_check_rad
            expected = sc.thread_pitch_m * self.turned / TWO_PI
            advance = s - self._s_seat
            self.metrics["advance_ratio"] = advance / expected
            if advance < sc.min_progress_ratio * expected:
                self.abort(
                    t,
                    Result.CROSS_THREAD,
                    f"advanced {advance * 1e3:.2f} mm in {self.turned / TWO_PI:.2f} turns, "
                    f"expected {expected * 1e3:.2f} mm",
                    oMcmd,
                )
                return
        if self.turned >= sc.target_turns * TWO_PI:
            self.end_reason = "target_turns"
            self._enter(Phase.END_OF_SCREWING, t, oMcmd)
            return
        if q[-1] >= self.wrist_upper - sc.wrist_margin_rad:
            if self.turned >= sc.min_turns * TWO_PI:
                self.end_reason = "wrist_limit"
                self._enter(Phase.END_OF_SCREWING, t, oMcmd)
            else:
                self.abort(
                    t,
                    Result.JOINT_LIMIT,
                    f"wrist joint limit after {self.turned / TWO_PI:.2f} turns "
                    f"(< min_turns {sc.min_turns:g})",
                    oMcmd,
                )
            return
        if abs(wrench[5]) > sc.jam_torque_Nm:
            self.abort(
                t,
                Result.JAM,
                f"thread torque {abs(wrench[5]):.2f} N*m above {sc.jam_torque_Nm:g} N*m "
                f"after {self.turned / TWO_PI:.2f} turns",
                oMcmd,
            )
            return
        if self._stalled(t):
            self.abort(
                t,
                Result.JAM,
                f"rotation stalled after {self.turned / TWO_PI:.2f} turns with torque applied",
                oMcmd,
            )

    # ---- end of screwing: torque off, keep the push, then reverse --------------------------
    def _enter_end_of_screwing(self, t, oMcmd):
        self.out.modes = _SCREW
        self.out.inertia_scale = self._screw_inertia()
        self.out.wrench_desired = self._wrench(fz=self.cfg.gains.desired_wrench[2])

    def _end_of_screwing(self, t, elapsed, oMtool, oMcmd, wrench, q):
        if elapsed >= self.cfg.screw.dwell_s:
            self._enter(Phase.SCREW_OUT, t, oMcmd)

    # ---- screw out: pull and turn back until the thread lets go -----------------------------
    def _enter_screw_out(self, t, oMcmd):
        w = np.asarray(self.cfg.gains.desired_wrench, dtype=float)
        self.out.modes = _SCREW
        self.out.inertia_scale = self._screw_inertia()
        self.out.wrench_desired = -w

    def _screw_out(self, t, elapsed, oMtool, oMcmd, wrench, q):
        """Released when the thread stops holding the pull (|fz| falls below 30 % of it) near
        the start angle, with the tip above the seat: then the bolt is free."""
        sc = self.cfg.screw
        s = self.axial(oMtool)
        seat = self._s_seat if self._s_seat is not None else s
        pull = self.cfg.gains.desired_wrench[2]
        free = wrench[2] > -0.3 * pull and s < seat and self.turned < 0.25 * TWO_PI
        if self._held(free, t, 0.1):
            self._enter(Phase.RETRACT, t, oMcmd)
            return
        if self.turned < -sc.reverse_turn_margin * TWO_PI:
            self.abort(t, Result.JAM, "the bolt did not come out of the thread", oMcmd)
        elif q[-1] <= self.wrist_lower + sc.wrist_margin_rad:
            self.abort(t, Result.JOINT_LIMIT, "wrist joint limit while screwing out", oMcmd)
        elif self._stalled(t):
            self.abort(t, Result.JAM, "rotation stalled while screwing out", oMcmd)

    def _stalled(self, t: float) -> bool:
        """Rotation slower than stall_speed for stall_s while torque is applied."""
        sc = self.cfg.screw
        return self._held(abs(self.omega_z) < sc.stall_speed_rad_s, t, sc.stall_s, "stall")

    # ---- retract: back away along -tool z, lateral axes free --------------------------------
    def _enter_retract(self, t, oMcmd):
        self.out.modes = _RETRACT
        self.out.wrench_desired = np.zeros(6)
        self._retract_start = oMcmd.copy()
        self._retract_T = self.cfg.retract.distance_m / self.cfg.retract.speed_mps

    def _retract(self, t, elapsed, oMtool, oMcmd, wrench, q):
        r = self.cfg.retract
        u = min(elapsed / self._retract_T, 1.0)
        start = self._retract_start
        self.out.oMref = pin.SE3(
            start.rotation, start.translation - start.rotation[:, 2] * (r.distance_m * u)
        )
        if elapsed > self._retract_T + 0.2:
            self._enter(Phase.DONE, t, oMcmd)

    def _done(self, t, elapsed, oMtool, oMcmd, wrench, q):
        self.out.modes = _ALL_POSITION

    def _idle(self, t, elapsed, oMtool, oMcmd, wrench, q):
        self.out.oMref = oMcmd

    # ---- summary ---------------------------------------------------------------------------
    def phases(self) -> list[dict]:
        return [{"name": h.name, "t_start": h.t_start, "t_end": h.t_end} for h in self.history]
