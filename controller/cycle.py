"""One control cycle: read -> compensate -> state machine -> admittance -> IK -> command.

Pure plumbing around the rules (like ros2_controllers' admittance controller): it takes a
Measurement and returns the joint command. It never raises in `update`: a violation becomes an
abort (safe retract) or a hold, with the reason kept in `fault`. `stop()` wins over everything:
the next `update` holds the last command, whatever else happens, a pause included.

`pause()` / `resume()` (the operator link was lost): an assembly keeps its compliant hold
(controller/assembly/pause.py) with the safety checks running; a calibration holds its last
command and its clock stands still. `abort_link_lost()`: the run ends with `link_lost`, an
assembly through the safe retract (backing out of the thread first).
"""

from __future__ import annotations

import enum

import numpy as np
import pinocchio as pin

from .admittance import AdmittanceGains, AdmittanceRule, check_stability
from .assembly import FORCE, POSITION, AssemblyStateMachine, Modes, Phase, Result
from .backend import FaultKind, Measurement
from .calibration_routine import CalibrationRoutine
from .config import ControllerConfig, GainsConfig
from .filters import LowPass
from .gravity import PayloadParams, compensation_map
from .kinematics import Kinematics
from .safety import SafetyMonitor
from .tare import Tare

# the wrist turns the bolt in these phases: its own limit is the state machine's to judge
_WRIST_TURNS = (Phase.SCREW_IN, Phase.SCREW_OUT)


# a backend's Measurement(ok=False): the result code by what failed (all of them hold)
BACKEND_FAULT_RESULTS = {
    FaultKind.SENSOR: Result.SENSOR_FAULT,
    FaultKind.DRIVE: Result.DRIVE_FAULT,
    FaultKind.BUS: Result.BUS_FAULT,
    FaultKind.GRIPPER: Result.GRIPPER_FAULT,
}


class Mode(enum.StrEnum):
    HOLD = "hold"
    CALIBRATE = "calibrate"
    ASSEMBLE = "assemble"


class ControlCycle:
    def __init__(
        self,
        cfg: ControllerConfig,
        kin: Kinematics,
        payload: PayloadParams,
        oMhole_nominal: pin.SE3,
        calibration_poses: np.ndarray | None = None,
    ):
        self.cfg = cfg
        self.kin = kin
        self.payload = payload
        self._tare = Tare()
        self.dt = cfg.dt
        s = cfg.safety
        self.base_gains = AdmittanceGains(
            np.asarray(cfg.gains.mass),
            np.asarray(cfg.gains.damping),
            np.asarray(cfg.gains.stiffness),
        )
        self.rule = AdmittanceRule(
            self.base_gains,
            cfg.dt,
            max_deflection=[s.max_correction_m] * 3 + [s.max_correction_rad] * 3,
            max_velocity=[s.max_speed_mps] * 3 + [s.max_speed_rad_s] * 3,
        )
        self.filter = LowPass(cfg.gains.filter_cutoff_hz, cfg.dt, 6)
        self.sm = AssemblyStateMachine(cfg, oMhole_nominal, (kin.lower[-1], kin.upper[-1]))
        self.safety = SafetyMonitor(
            s, kin.lower, kin.upper, kin.joint_names, kin.velocity_limit * cfg.dt
        )
        self.oMhole_nominal = oMhole_nominal
        self.calibration_poses = calibration_poses
        self.calibration: CalibrationRoutine | None = None
        self.sMt = kin.sensor_M_tool()
        self._fold_payload()
        self.mode = Mode.HOLD
        self.fault = ""
        self._stop = False
        self._pending: Mode | None = None  # a start asked for, begun at the next cycle
        self._modes: Modes | None = None
        self._scale: tuple[float, ...] | None = None
        self._phase: Phase | None = None
        self.q_cmd: np.ndarray = np.zeros(kin.nq)  # set from the first measurement
        self._started = False
        self._cal_shift = 0.0  # time the calibration spent paused [s]
        self._cal_paused_at: float | None = None  # robot time its pause began; None: running
        self.wrench_tool = np.zeros(6)  # compensated, filtered, tool frame, applied convention
        self.wrench_raw_tool = np.zeros(6)  # compensated, unfiltered
        self.wrench_desired = np.zeros(6)
        self.oMtool = pin.SE3.Identity()
        self.oMcmd = pin.SE3.Identity()
        self.t = 0.0
        self._t_prev = 0.0  # robot time of the previous cycle
        self._wall_gap = 0.0  # the runner's wall-clock gap before this cycle (loop_gap)
        self._gap_limit = cfg.safety.max_cycle_gap_s

    # ---- commands (called between cycles) --------------------------------------------------
    def start_assembly(self) -> None:
        self._stop = False
        self._pending = Mode.ASSEMBLE

    def start_calibration(self) -> None:
        if self.calibration_poses is None:
            raise ValueError("no calibration poses configured for this robot (home.toml)")
        self._stop = False
        self._pending = Mode.CALIBRATE

    def stop(self) -> None:
        """Hold the arm where it is commanded now, from the next cycle on."""
        self._stop = True

    @property
    def paused(self) -> bool:
        if self.mode == Mode.ASSEMBLE:
            return self.sm.paused
        return self.mode == Mode.CALIBRATE and self._cal_paused_at is not None

    def pause(self) -> bool:
        """Hold where the arm is, compliant, from the next cycle on (between cycles); False
        when nothing moves or it is paused already."""
        if self.mode == Mode.ASSEMBLE:
            return self.sm.pause(self.t, self.wrench_tool)
        if self.mode == Mode.CALIBRATE and self._cal_paused_at is None:
            self._cal_paused_at = self.t
            return True
        return False

    def resume(self) -> bool:
        """Go on where the pause began (between cycles); False when not paused."""
        if self.mode == Mode.ASSEMBLE:
            return self.sm.resume(self.t)
        if self.mode == Mode.CALIBRATE and self._cal_paused_at is not None:
            self._cal_shift += self.t - self._cal_paused_at
            self._cal_paused_at = None
            return True
        return False

    def abort_link_lost(self, reason: str) -> None:
        """End the run with link_lost (between cycles): an assembly retracts (backing out of
        the thread first), a calibration (in free space) holds where it is."""
        if self.mode == Mode.ASSEMBLE:
            self.sm.abort(self.t, Result.LINK_LOST, reason, self.oMcmd)
        elif self.mode == Mode.CALIBRATE:
            self.fault = reason
            self._cal_paused_at = None
            self.mode = Mode.HOLD

    def loop_gap(self, gap_s: float, limit_s: float | None = None) -> None:
        """The runner of a real-time backend measured gap_s [s] of wall time since the previous
        cycle (its robot time counts cycles, not seconds): the next update holds if it exceeds
        limit_s (the backend's tolerance; None: safety.max_cycle_gap_s)."""
        limit = self.cfg.safety.max_cycle_gap_s if limit_s is None else limit_s
        if gap_s > limit:
            self._wall_gap = max(self._wall_gap, gap_s)
            self._gap_limit = limit

    def set_payload(self, payload: PayloadParams) -> None:
        self.payload = payload

    def check_gains(self, gains: GainsConfig) -> AdmittanceGains:
        """Validate a gain set against this loop: raises UnstableGainsError (naming the field
        and axis) or ConfigError, and changes nothing. Checks the base set and every variant a
        phase uses (zero stiffness on force axes, scaled mass and damping)."""
        base = AdmittanceGains(
            np.asarray(gains.mass), np.asarray(gains.damping), np.asarray(gains.stiffness)
        )
        check_stability(base, self.dt, self.rule.margin)
        k = self.cfg.screw.compliance_slowdown
        for scale in (np.ones(6), np.array([k, k, 1.0, k, k, 1.0])):
            check_stability(
                AdmittanceGains(
                    np.asarray(base.mass) * scale, np.asarray(base.damping) * scale, np.zeros(6)
                ),
                self.dt,
                self.rule.margin,
            )
        LowPass(gains.filter_cutoff_hz, self.dt, 6)  # raises ConfigError outside (0, Nyquist)
        return base

    def set_gains(self, gains: GainsConfig, ramp_s: float = 0.5) -> None:
        """Apply a validated gain set atomically: M, B, K ramp over ramp_s; the desired wrench
        applies from the next phase on; the filter cut-off at once. On error nothing changes."""
        base = self.check_gains(gains)
        self.cfg = self.cfg.model_copy(update={"gains": gains})
        self.sm.cfg = self.cfg
        self.base_gains = base
        self.filter.set_cutoff(gains.filter_cutoff_hz)
        if self._modes is not None and self._scale is not None and self.mode == Mode.ASSEMBLE:
            self._set_modes(self._modes, self._scale, ramp_s)

    # ---- the cycle -------------------------------------------------------------------------
    def update(self, m: Measurement) -> np.ndarray:
        self.t = m.t
        q = m.q
        if not self._started:
            self._started = True
            self.q_cmd = q.copy()
            self.safety.reset(m.t)
            self._t_prev = m.t
        gap, limit = m.t - self._t_prev, self.cfg.safety.max_cycle_gap_s
        if self._wall_gap:
            gap, limit = self._wall_gap, self._gap_limit
            self._wall_gap = 0.0
        self._t_prev = m.t
        oMtool, oMsensor, J = self.kin.tool_state(q)
        self.oMtool, self._J = oMtool, J
        raw_tool = self._compensate_to_tool(m.wrench_raw, oMsensor.rotation)
        untrusted = self.safety.check_reading(raw_tool, m.wrench_raw)
        if untrusted is None:  # a non-finite sample never reaches the filter
            self.wrench_raw_tool = raw_tool
            self.wrench_tool = self.filter(raw_tool)

        if self._stop:
            self._stop = False
            self._pending = None
            if self.mode == Mode.ASSEMBLE:
                self.sm.stop(m.t, self.oMcmd)
            elif self.mode == Mode.CALIBRATE:
                self.fault = "calibration stopped by the operator"
            self._cal_paused_at = None
            self.mode = Mode.HOLD
            return self.q_cmd
        if gap > limit and self.mode != Mode.HOLD:
            stall = self.safety.check_gap(gap, limit)
            return self._hold(stall[1], stall[0])
        if self._pending is not None:
            self._begin(self._pending, m, oMtool)
            self._pending = None
        if not m.ok:
            return self._hold(f"backend fault: {m.fault}", BACKEND_FAULT_RESULTS[m.fault_kind])
        if untrusted is not None and self.mode != Mode.HOLD:
            return self._hold(untrusted[1], untrusted[0])
        sensor = self.safety.check_sensor(m.t, m.wrench_fresh)
        if sensor is not None and self.mode != Mode.HOLD:
            return self._hold(sensor[1], sensor[0])
        if self.mode == Mode.HOLD:
            return self.q_cmd
        if self.mode == Mode.CALIBRATE:
            return self._calibrate(m, oMsensor)
        return self._assemble(m, oMtool, oMsensor)

    def _compensate_to_tool(self, raw: np.ndarray, rot_base_sensor: np.ndarray) -> np.ndarray:
        """sMt.actInv(compensate(raw, rot_base_sensor, payload)) with the constant parts folded
        into one (6, 10) product (the same linear map, fewer calls on the hot path)."""
        if self.payload is not self._folded_payload:  # frozen: a new payload is a new object
            self._fold_payload()
        # ndarray.dot, not @: on arrays this small it costs about half as much per call
        u = self._fold_input  # [weight in sensor axes (3); raw (6); 1]
        u[:3] = self._weight_base.dot(rot_base_sensor)  # = R^T (m g d)
        u[3:9] = raw
        return self._fold_matrix.dot(u)

    def _fold_payload(self) -> None:
        """The payload's compensation_map: tool wrench = A @ [R^T m g d; raw; 1]."""
        p = self.payload
        self._fold_matrix, self._weight_base = compensation_map(p, self.sMt)
        self._fold_input = np.zeros(10)
        self._fold_input[9] = 1.0
        self._folded_payload = p

    def _begin(self, mode: Mode, m: Measurement, oMtool: pin.SE3) -> None:
        self.fault = ""
        self.q_cmd = m.q.copy()
        self.oMcmd = oMtool.copy()
        self.safety.reset(m.t)
        if mode == Mode.ASSEMBLE:
            self._tare.reset()
            self.rule.reset()
            self.filter.reset(self.wrench_raw_tool)
            self._modes = None
            self.safety.set_workspace(oMtool.translation, self.oMhole_nominal.translation)
            self.sm.start(m.t, oMtool)
            self._phase = self.sm.phase
        else:
            assert self.calibration_poses is not None  # start_calibration checked it
            self.calibration = CalibrationRoutine(self.calibration_poses, self.cfg.calibration)
            # it ends at home, so that every assembly after it starts there, wherever the arm
            # was (a hardware cell keeps the pose a faulted or stopped run left it in)
            self.calibration.start(m.t, m.q, self.kin.q_home)
            self._cal_shift, self._cal_paused_at = 0.0, None
        self.mode = mode

    def _hold(self, reason: str, result: Result) -> np.ndarray:
        """Hold the last command: used when the sensor or the drives cannot be trusted."""
        self.fault = reason
        if self.mode == Mode.ASSEMBLE:
            self.sm.hold(self.t, result, reason, self.oMcmd)
        self.mode = Mode.HOLD
        return self.q_cmd

    def _calibrate(self, m: Measurement, oMsensor: pin.SE3) -> np.ndarray:
        cal = self.calibration
        assert cal is not None  # _begin made it
        if self._cal_paused_at is not None:  # paused: hold the last command, the clock stops
            return self.q_cmd
        t = m.t - self._cal_shift  # the calibration's clock: robot time minus its pauses
        q_cmd = cal.update(t, m.q, m.wrench_raw, oMsensor.rotation, m.wrench_fresh)
        self.q_cmd = q_cmd
        if cal.finished:
            if cal.result is not None:
                self.set_payload(cal.result.params)
            else:
                self.fault = f"calibration failed: {cal.error}"
            self.mode = Mode.HOLD
        return q_cmd

    def _assemble(self, m: Measurement, oMtool: pin.SE3, oMsensor: pin.SE3) -> np.ndarray:
        sm = self.sm
        out = sm.update(
            m.t,
            oMtool,
            self.oMcmd,
            self.wrench_tool,
            m.q,
            self.wrench_raw_tool,
            m.gripper_closed,
            m.gripper_force_N,
        )
        if out.tare:
            if m.wrench_fresh:
                self._tare.add(m.wrench_raw, oMsensor.rotation, self.payload)
        elif self._tare.n:
            self._finish_tare()
        if sm.phase != self._phase:  # bumpless: the new phase starts from the current command
            self._phase = sm.phase
            self.rule.reset()
        # by value: a phase that rebuilt an equal tuple must not reset the gains
        if out.modes != self._modes or out.inertia_scale != self._scale:
            self._set_modes(out.modes, out.inertia_scale)
        self.wrench_desired = out.wrench_desired
        err = out.wrench_desired - self.wrench_tool
        self.rule.step(err, self._selected)
        oMcmd_prev = self.oMcmd  # where the tool was sent last cycle
        self.oMcmd = self.rule.command(out.oMref)
        ik = self.cfg.ik
        q_cmd = self.kin.ik_step_from(m.q, oMtool, self._J, self.oMcmd, ik.damping, ik.max_step_rad)
        safety = self.safety
        q_cmd = safety.limit_joint_step(q_cmd, self.q_cmd)
        violation = (
            safety.check_wrench(self.wrench_raw_tool)
            or safety.check_workspace(self.oMcmd.translation)
            or safety.check_joints(q_cmd, skip_last=self._phase in _WRIST_TURNS)
            or safety.check_tracking(m.q, self.q_cmd)
            or safety.check_tool(
                oMtool.translation, oMcmd_prev.translation, oMtool.rotation, oMcmd_prev.rotation
            )
        )
        if violation is not None and sm.phase not in (Phase.DONE, Phase.IDLE):
            result, reason = violation
            self.fault = reason
            if result == Result.TRACKING_ERROR:
                return self._hold(reason, result)
            if result == Result.WORKSPACE_LIMIT:
                self.oMcmd = oMcmd_prev  # the last command inside the box: retract from there
            sm.abort(m.t, result, reason, self.oMcmd)
            if result in (Result.JOINT_LIMIT, Result.WORKSPACE_LIMIT):
                q_cmd = self.q_cmd  # never command past the limit: hold this cycle
        self.q_cmd = q_cmd
        if sm.finished:
            self.mode = Mode.HOLD
        return q_cmd

    def _finish_tare(self) -> None:
        """The approach's still window ended: move the bias by the mean error seen in it. A
        window cut short by a failure (a cap, a spike) is dropped: its readings are suspect."""
        if self.sm.result != Result.NONE:
            self._tare.reset()
            return
        c = self._tare.correction()
        self.set_payload(self._tare.apply(self.payload))
        self.sm.metrics["tare_force_N"] = float(np.linalg.norm(c[:3]))
        self.sm.metrics["tare_torque_Nm"] = float(np.linalg.norm(c[3:]))
        self._tare.reset()

    def _set_modes(self, modes: Modes, scale: tuple[float, ...], ramp_s: float = 0.0) -> None:
        """Gains of a phase: base gains, zero stiffness on FORCE axes, scaled M and B."""
        self._modes, self._scale = modes, scale
        self._selected = tuple(mo != POSITION for mo in modes)
        g = self.base_gains
        k = np.array(g.stiffness, dtype=float)
        k[[i for i, mo in enumerate(modes) if mo == FORCE]] = 0.0
        s = np.asarray(scale, dtype=float)
        target = AdmittanceGains(np.asarray(g.mass) * s, np.asarray(g.damping) * s, k)
        if ramp_s > 0:
            self.rule.ramp_to(target, ramp_s)
        else:
            self.rule.set_gains(target)
