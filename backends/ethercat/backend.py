"""`EtherCATBackend`: the arm's CiA 402 drives and the Axia80 behind controller.backend.Backend.

One process-data frame per control cycle, always exchanged in the calling thread (the control
loop's real-time thread): `write()` packs and sends, the next `read()` receives it (the slaves
answer within the cycle), checks the working counter and decodes. Between a public call's return
and the next one exactly one frame is in flight.

Faults detected in `read()` (working counter low for N cycles or no frame, a slave out of OP,
a drive fault with its 0x603F code, a drive leaving operation enabled, a sensor status error,
stale sensor data, a following error beyond its bound) put the backend in FAULT: that cycle's
Measurement is not ok and names the cause, and that same cycle's `write()` already sends the
fault reaction (controlword 0x0002 quick stop to every drive, or a hold). `activate()` recovers
once the cause is gone, or raises saying what is still wrong. No SDO is sent while in OP.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable

import numpy as np
import pysoem

from controller.backend import BackendState, Measurement
from controller.errors import BackendError, ConfigError

from . import bringup
from .axia80 import (
    BiasCommand,
    BiasPhase,
    Calibration,
    StaleDetector,
    describe_status,
    status_is_error,
)
from .cia402 import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_QUICK_STOP,
    CW_SWITCH_ON,
    EnableError,
    Enabler,
    State,
    decode_state,
    is_fault,
)
from .config import EtherCATConfig, JointSlave, SensorSlave, load_ethercat_config
from .error_codes import describe_error_code
from .pdo import AXIA_IN, AXIA_OUT, CSP, DRIVE_IN, DRIVE_OUT, ArmScale, JointScale

log = logging.getLogger(__name__)

HOLD_AFTER_ENABLE_S = 0.02  # enabled drives hold the actual position this long before moving
RECOVERY_S = 1.0  # activate() after a fault waits at most this long for the cause to go [s]


class EtherCATBackend:
    name = "ethercat"
    realtime = True

    def __init__(
        self,
        cfg: EtherCATConfig,
        ifname: str,
        velocity_limit: np.ndarray,
        *,
        master_factory: Callable[[], pysoem.Master] = pysoem.Master,
    ):
        """velocity_limit: per joint [rad/s], bounds the target step per cycle."""
        n = len(cfg.joints)
        if len(velocity_limit) != n:
            raise ConfigError(
                f"the EtherCAT config has {n} joints, the robot model {len(velocity_limit)}"
            )
        self.cfg, self.ifname, self.dt = cfg, ifname, cfg.cycle_s
        self.state = BackendState.UNCONFIGURED
        self.t = 0.0
        self.fault = ""
        self.warnings: list[str] = []
        self.timings: dict[str, float] = {}  # bring-up durations [s]
        self.calibration: Calibration | None = None
        self._master_factory = master_factory
        self._m = None
        self._joint_pos = [i for i, c in enumerate(cfg.slaves) if isinstance(c, JointSlave)]
        self._sensor_pos = next(
            (i for i, c in enumerate(cfg.slaves) if isinstance(c, SensorSlave)), None
        )
        self.scale = ArmScale([JointScale.of(j) for j in cfg.joints])
        self._dq_max = np.asarray(velocity_limit, dtype=float) * self.dt
        self._timeout_us = round(cfg.frame_timeout_s * 1e6)
        self._step_cycles = max(1, round(cfg.enable_step_timeout_s / self.dt))
        # process image, decoded (the drive lists are per joint, in joint order)
        self._sw = [0] * n
        self._mode = [0] * n
        self._err = [0] * n
        self._ferr = [0] * n
        self._pos = np.zeros(n)  # position actual [counts]
        self._vel = np.zeros(n)  # velocity actual [counts/s]
        self._target_rad = np.zeros(n)
        self._target = [0] * n  # target position [counts]
        self._counts = np.zeros(6)  # F/T [counts]
        self._status = 0
        self._counter = 0
        self._fresh = False
        self._out = [
            bytearray(AXIA_OUT.size if i == self._sensor_pos else DRIVE_OUT.size)
            for i in range(len(cfg.slaves))
        ]
        self._bias = BiasCommand()
        self._stale = StaleDetector(cfg.sensor_stale_cycles)
        self._bad_cycles = 0  # in a row with the working counter low or no frame
        self._in_flight = False
        self._hold_at = [0] * n
        self._next_t = 0.0
        self.expected_wkc = 0
        self.last_wkc = 0
        self.cycles = 0
        self.wkc_errors = 0  # cycles with the working counter below expected (frame came back)
        self.frames_lost = 0  # cycles with no frame back
        self.bad_frames: deque[tuple[int, int]] = deque(maxlen=64)  # (cycle, wkc), diagnostics
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        self.wrench_raw = np.zeros(6)

    # ---- lifecycle -------------------------------------------------------------------------
    def configure(self) -> None:
        if self.state not in (BackendState.UNCONFIGURED, BackendState.INACTIVE):
            raise BackendError(
                f"configure() needs state unconfigured or inactive, not {self.state.value}"
            )
        if self._m is not None:
            self._close_master()
        t0 = time.perf_counter()
        m = bringup.open_master(self.ifname, self._master_factory)
        try:
            bringup.discover(m, self.ifname)
            bringup.check_identities(bringup.slave_infos(m), self.cfg)
            self.timings["scan_s"] = time.perf_counter() - t0
            bringup.map_process_data(m, self.cfg)
            self.calibration = bringup.read_sensor_calibration(m, self.cfg)
            self.warnings = bringup.check_drive_scaling(m, self.cfg)
            self._m, self._slaves = m, list(m.slaves)
            self.expected_wkc = m.expected_wkc
            self._in_flight = False
            self._exchange_holding(CW_DISABLE_VOLTAGE)  # targets = actual before OP
            self._send()
            bringup.request_op(m, self._timeout_us)
        except BaseException:
            self._m = None
            m.close()
            raise
        self._in_flight = False
        self._exchange_holding(CW_DISABLE_VOLTAGE)
        self._send()
        self.timings["open_to_op_s"] = time.perf_counter() - t0
        self.t = 0.0
        self.state = BackendState.INACTIVE

    def activate(self) -> None:
        """CiA 402 enable of every drive (fault reset, shutdown, switch on, enable operation)
        with the target held at the actual position; after a fault, first the recovery."""
        if self.state not in (BackendState.INACTIVE, BackendState.FAULT):
            raise BackendError(f"activate() needs state inactive or fault, not {self.state.value}")
        t0 = time.perf_counter()
        self._recover()
        self._enable()
        self.fault = ""
        self._bad_cycles = 0
        self._stale.reset()
        self._target_rad[:] = self.q
        self._bias = BiasCommand()
        self.timings["enable_s"] = time.perf_counter() - t0
        self.state = BackendState.ACTIVE

    def deactivate(self) -> None:
        """Disable operation (the drives hold with their brakes per 0x605C), then shutdown."""
        if self.state != BackendState.ACTIVE:
            return
        deadline = self._step_cycles
        for _ in range(deadline):
            self._exchange_holding(CW_SWITCH_ON)
            self._send()
            if all(decode_state(sw) == State.SWITCHED_ON for sw in self._sw):
                break
            self._pace()
        self.state = BackendState.INACTIVE

    def close(self) -> None:
        if self._m is not None:
            try:
                for _ in range(3):
                    self._exchange_holding(CW_DISABLE_VOLTAGE)
                    self._send()
                self._receive()
                self._m.state = pysoem.INIT_STATE
                self._m.write_state()
            except Exception as exc:  # closing must not fail on a dead bus
                log.warning("EtherCAT close: %s", exc)
            self._close_master()
        self.state = BackendState.CLOSED

    def bias_sensor(self) -> None:
        """Tare the Axia80 (its own bias command): Control 1 bit 0 for 2 cycles, then cleared,
        done when the busy bit is clear. Runs in the next write()s; see `bias_busy`."""
        if self._sensor_pos is None:
            raise BackendError("bias_sensor(): no ft_sensor slave in the EtherCAT config")
        if self.state != BackendState.ACTIVE:
            raise BackendError(f"bias_sensor() needs state active, not {self.state.value}")
        self._bias.request()

    def slave_states(self) -> list[bringup.SlaveInfo]:
        """Every slave's identity, AL state and AL status code (register reads, no SDO); call
        it from the thread that runs the cycle, between a read() and a write() or outside."""
        if self._m is None:
            raise BackendError("slave_states() needs a configured backend")
        return bringup.slave_infos(self._m)

    @property
    def dc_time_ns(self) -> int:
        """The distributed clock (ns) from the last frame; 0 without DC."""
        return self._m.dc_time if self._m is not None and self.cfg.dc else 0

    @property
    def bias_busy(self) -> bool:
        return self._bias.busy

    # ---- cycle -----------------------------------------------------------------------------
    def read(self) -> Measurement:
        if self.state not in (BackendState.ACTIVE, BackendState.FAULT):
            raise BackendError(f"read() needs state active, not {self.state.value}")
        wkc = self._receive()
        if wkc >= self.expected_wkc:
            self._bad_cycles = 0
            self._decode()
            if self.state == BackendState.ACTIVE:
                cause = self._check_inputs()
                if cause:
                    self._trip(cause)
        else:
            self._fresh = False
            self._bad_cycles += 1
            self.bad_frames.append((self.cycles, wkc))
            if self.state == BackendState.ACTIVE:
                cause = self._check_wkc(wkc)
                if cause:
                    self._trip(cause)
        ok = self.state == BackendState.ACTIVE
        return Measurement(
            t=self.t,
            q=self.q.copy(),
            dq=self.dq.copy(),
            wrench_raw=self.wrench_raw.copy(),
            wrench_fresh=self._fresh and ok,
            ok=ok,
            fault=self.fault,
        )

    def write(self, q_cmd: np.ndarray) -> None:
        if self.state not in (BackendState.ACTIVE, BackendState.FAULT):
            raise BackendError(f"write() needs state active, not {self.state.value}")
        error = None
        if self.state == BackendState.ACTIVE and self._bad_cycles == 0:
            error = self._step_targets(q_cmd)
        if self.state == BackendState.ACTIVE:
            self._pack_drives(CW_ENABLE_OPERATION)
            control1 = self._bias.control1(self._status)
            if self._bias.phase == BiasPhase.FAILED:
                self._bias.phase = BiasPhase.IDLE
                log.warning("Axia80 bias: busy bit did not clear (status %s)", self._status)
        else:
            self._fault_reaction()
            control1 = 0
        if self._sensor_pos is not None:
            AXIA_OUT.pack_into(self._out[self._sensor_pos], 0, control1, 0)
        self._send()
        self.t += self.dt
        if error:
            raise BackendError(error)

    # ---- the checks ------------------------------------------------------------------------
    def _check_inputs(self) -> str:
        names = self.cfg.joints
        for k, sw in enumerate(self._sw):
            state = decode_state(sw)
            if state != State.OPERATION_ENABLED:
                if is_fault(sw):
                    return (
                        f"drive {names[k].name} fault: 0x603F = {describe_error_code(self._err[k])}"
                        f" (statusword 0x{sw:04X})"
                    )
                return (
                    f"drive {names[k].name} left operation enabled: {state.value} "
                    f"(statusword 0x{sw:04X})"
                )
            ferr = abs(self._ferr[k]) / self.scale.per_rad[k]
            if ferr > self.cfg.following_error_rad:
                return (
                    f"joint {names[k].name} following error {ferr:.7f} rad > "
                    f"{self.cfg.following_error_rad:g} rad (0x60F4 = {self._ferr[k]} counts)"
                )
        if self._sensor_pos is not None:
            if status_is_error(self._status):
                return f"force sensor status {describe_status(self._status)}"
            if self._stale.stale:
                return (
                    f"force sensor data stale: sample counter {self._counter} unchanged for "
                    f"{self._stale.unchanged} cycles"
                )
        return ""

    def _check_wkc(self, wkc: int) -> str:
        """A frame came back short (a slave out of OP is named at once, from its AL status
        registers), or none came back; transient errors are tolerated for N cycles."""
        if wkc >= 0:
            self.wkc_errors += 1
            report = bringup.state_report(self._m)
            if report:
                return f"working counter {wkc} < {self.expected_wkc}: slave left OP: " + "; ".join(
                    report
                )
        else:
            self.frames_lost += 1
        if self._bad_cycles >= self.cfg.wkc_error_cycles:
            if wkc < 0:
                return f"no process-data frame came back for {self._bad_cycles} cycles"
            return (
                f"working counter {wkc} < {self.expected_wkc} for {self._bad_cycles} cycles "
                "(a slave skips its process data)"
            )
        return ""

    def _trip(self, cause: str) -> None:
        self.fault = cause
        self.state = BackendState.FAULT
        self._hold_at = list(self._target)  # a 'hold' reaction keeps these targets
        log.error("EtherCAT fault: %s", cause)

    def _fault_reaction(self) -> None:
        if self.cfg.fault_reaction == "hold":
            self._pack_drives(CW_ENABLE_OPERATION, self._hold_at)
        else:
            self._target = [round(p) for p in self._pos.tolist()]
            self._pack_drives(CW_QUICK_STOP)

    # ---- process data ----------------------------------------------------------------------
    def _send(self) -> None:
        for slave, buf in zip(self._slaves, self._out, strict=True):
            slave.output = bytes(buf)
        self._m.send_processdata()
        self._in_flight = True

    def _receive(self) -> int:
        if not self._in_flight:
            self._send()
        self._in_flight = False
        wkc = self._m.receive_processdata(self._timeout_us)
        self.last_wkc = wkc
        self.cycles += 1
        return wkc

    def _decode(self) -> None:
        for k, i in enumerate(self._joint_pos):
            sw, pos, vel, _tq, mode, _pad, err, ferr = DRIVE_IN.unpack_from(self._slaves[i].input)
            self._sw[k], self._mode[k], self._err[k], self._ferr[k] = sw, mode, err, ferr
            self._pos[k], self._vel[k] = pos, vel
        self.scale.to_rad(self._pos, self.q)
        self.scale.vel_to_rad_s(self._vel, self.dq)
        if self._sensor_pos is not None and self.calibration is not None:
            v = AXIA_IN.unpack_from(self._slaves[self._sensor_pos].input)
            self._counts[:] = v[:6]
            self._status, counter = v[6], v[7]
            self._fresh = counter != self._counter
            self._counter = counter
            self._stale.update(counter)
            self.wrench_raw = self.calibration.wrench(self._counts, np.empty(6))

    def _step_targets(self, q_cmd: np.ndarray) -> str:
        """Move the targets towards q_cmd by at most velocity_limit * dt per joint."""
        q_cmd = np.asarray(q_cmd, dtype=float)
        if q_cmd.shape != self._target_rad.shape or not np.all(np.isfinite(q_cmd)):
            cause = f"q_cmd must be {len(self._target)} finite numbers, got {q_cmd!r}"
            self._trip(cause)
            return cause
        step = np.clip(q_cmd - self._target_rad, -self._dq_max, self._dq_max)
        self._target_rad += step
        try:
            self._target = self.scale.to_counts(self._target_rad)
        except ValueError as exc:
            self._trip(str(exc))
            return str(exc)
        return ""

    def _pack_drives(self, controlword: int, targets: list[int] | None = None) -> None:
        targets = self._target if targets is None else targets
        for k, i in enumerate(self._joint_pos):
            DRIVE_OUT.pack_into(self._out[i], 0, controlword, targets[k], 0, 0, CSP, 0)

    def _exchange_holding(self, controlword: int) -> int:
        """One cycle outside ACTIVE: receive, decode, targets = actual; packs `controlword`
        (the caller sends). Returns the working counter."""
        wkc = self._receive()
        if wkc >= self.expected_wkc:
            self._decode()
        self._target = [round(p) for p in self._pos.tolist()]
        self._pack_drives(controlword)
        if self._sensor_pos is not None:
            AXIA_OUT.pack_into(self._out[self._sensor_pos], 0, 0, 0)
        return wkc

    # ---- recovery and enable ---------------------------------------------------------------
    def _recover(self) -> None:
        """After a fault: slaves back to OP, then `window` clean cycles in a row (working
        counter, sensor status, a moving sample counter) before the drives are re-enabled.
        A slave that drops out of OP again meanwhile is acknowledged again (at most 3 times);
        gives up after RECOVERY_S naming what is still wrong."""
        self._receive()  # the frame in flight
        bringup.recover_op(self._m, self.cfg, self._timeout_us)
        window = max(self.cfg.sensor_stale_cycles, self.cfg.wkc_error_cycles) + 5
        clean, acks, counters, problem = 0, 0, set(), ""
        limit = max(round(RECOVERY_S / self.dt), 2 * window)
        for _ in range(limit):
            cw = CW_DISABLE_VOLTAGE if self._any_fault() else CW_QUICK_STOP
            wkc = self._exchange_holding(cw)
            self._send()
            self._pace()
            problem = self._window_problem(wkc)
            if problem:
                clean = 0
                counters.clear()
                if wkc >= 0 and wkc < self.expected_wkc and acks < 3:
                    acks += 1
                    self._receive()
                    bringup.recover_op(self._m, self.cfg, self._timeout_us)
                continue
            clean += 1
            counters.add(self._counter)
            if clean >= window:
                if self._sensor_pos is None or len(counters) >= 2:
                    return
                problem = (
                    f"force sensor sample counter frozen at {self._counter} for {clean} cycles"
                )
        raise BackendError(f"still faulty after {limit * self.dt:g} s: {problem}")

    def _window_problem(self, wkc: int) -> str:
        if wkc < 0:
            return "no process-data frame comes back"
        if wkc < self.expected_wkc:
            return f"working counter {wkc} < {self.expected_wkc}" + "".join(
                f"; {r}" for r in bringup.state_report(self._m)
            )
        if self._sensor_pos is not None and status_is_error(self._status):
            return f"force sensor status {describe_status(self._status)}"
        return ""

    def _any_fault(self) -> bool:
        return any(is_fault(sw) for sw in self._sw)

    def _enable(self) -> None:
        cfg = self.cfg
        enablers = [Enabler(self._step_cycles, cfg.fault_reset_tries) for _ in cfg.joints]
        hold = max(1, round(HOLD_AFTER_ENABLE_S / self.dt))
        budget = self._step_cycles * (6 + 2 * cfg.fault_reset_tries)
        bad = acks = 0
        for _ in range(budget):
            wkc = self._receive()
            if wkc < self.expected_wkc:
                bad += 1
                report = bringup.state_report(self._m) if wkc >= 0 else []
                if report and acks < 3:  # e.g. an SM watchdog while the host stalled
                    acks += 1
                    log.warning("enable: slave left OP, acknowledging: %s", "; ".join(report))
                    bringup.recover_op(self._m, cfg, self._timeout_us)
                    enablers = [
                        Enabler(self._step_cycles, cfg.fault_reset_tries) for _ in cfg.joints
                    ]
                elif bad >= cfg.wkc_error_cycles:
                    raise BackendError(
                        f"enable failed: working counter {wkc} < {self.expected_wkc}"
                        + "".join(f"; {r}" for r in report)
                    )
                self._send()
                self._pace()
                continue
            bad = 0
            self._decode()
            self._target = [round(p) for p in self._pos.tolist()]
            for k, i in enumerate(self._joint_pos):
                try:
                    cw = enablers[k].step(self._sw[k], self._mode[k])
                except EnableError as exc:
                    self._send()
                    raise BackendError(
                        f"drive {cfg.joints[k].name} did not enable: {exc}; 0x603F = "
                        f"{describe_error_code(self._err[k])}"
                    ) from None
                DRIVE_OUT.pack_into(self._out[i], 0, cw, self._target[k], 0, 0, CSP, 0)
            if self._sensor_pos is not None:
                AXIA_OUT.pack_into(self._out[self._sensor_pos], 0, 0, 0)
            self._send()
            if all(e.done for e in enablers):
                hold -= 1
                if hold <= 0:
                    return
            self._pace()
        raise BackendError(
            "enable failed: not every drive reached operation enabled within "
            f"{budget * self.dt:.1f} s: "
            + ", ".join(
                f"{j.name} {decode_state(sw).value} (0x{sw:04X})"
                for j, sw in zip(cfg.joints, self._sw, strict=True)
            )
        )

    def _pace(self) -> None:
        """Cycles run by the backend itself (enable, recovery) keep the bus period."""
        now = time.perf_counter()
        t = self._next_t
        t = t + self.dt if now - t < 2 * self.dt else now + self.dt
        self._next_t = t
        remaining = t - now
        if remaining > 0:
            time.sleep(remaining)

    def _close_master(self) -> None:
        try:
            self._m.close()
        finally:
            self._m = None
            self._in_flight = False


def build_backend(app, kin, ifname: str | None = None, config_path=None) -> EtherCATBackend:
    """The backend for `app` (pipebolt AppConfig) and `kin` (Kinematics), from
    config/ethercat.toml (or config_path); ifname overrides the file's interface."""
    cfg = load_ethercat_config(config_path)
    if len(cfg.joints) != kin.nq:
        raise ConfigError(
            f"the EtherCAT config has {len(cfg.joints)} joint drives, the robot model has "
            f"{kin.nq} joints ({', '.join(kin.joint_names)})"
        )
    if abs(app.controller.dt - cfg.cycle_s) > 1e-12:
        raise ConfigError(
            f"controller.dt = {app.controller.dt} s but the EtherCAT cycle_s = {cfg.cycle_s} s; "
            "they must be equal (one bus cycle per control cycle)"
        )
    return EtherCATBackend(cfg, ifname or cfg.interface, kin.velocity_limit)
