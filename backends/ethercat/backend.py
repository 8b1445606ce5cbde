"""`EtherCATBackend`: the arm's CiA 402 drives and the Axia80 behind controller.backend.Backend.

One process-data frame per control cycle, always exchanged in the calling thread (the control
loop's real-time thread): `write()` packs and sends, the next `read()` receives it (the slaves
answer within the cycle), checks the working counter and decodes. Between a public call's return
and the next one exactly one frame is in flight.

Faults detected in `read()` (working counter low for N cycles or no frame, a slave out of OP,
a drive fault with its 0x603F code, a drive leaving operation enabled, a sensor status error,
stale sensor data, a following error beyond its bound: faults.py) put the backend in FAULT:
that cycle's Measurement is not ok and names the cause, and that same cycle's `write()` already
sends the fault reaction (controlword 0x0002 quick stop to every drive, or a hold). A short
frame within the tolerance holds the targets for that cycle. `activate()` recovers once the
cause is gone, or raises saying what is still wrong (activation.py). No SDO while in OP.
Each cause has its kind (Measurement.fault_kind: drive, bus, sensor, gripper), from which the
controller takes the run's result code (drive_fault, bus_fault, sensor_fault, gripper_fault).

The gripper (config `[gripper]`, optional): `grip(closed)` sets the valve's output bit (in the
next frame; outputs follow in OP only), Measurement.gripper_closed is the closed sensor's input
bit, gripper_force_N the configured nominal holding force while that bit is on (NaN when no
force is configured, or open). The sensor must follow a command within follow_timeout_s, else
a gripper fault (read(), as every other fault). Without `[gripper]`, grip() refuses and says
what to add, and gripper_closed stays True (the bolt is taken as held).
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable

import numpy as np
import pysoem

from controller.backend import BackendState, FaultKind, Measurement
from controller.errors import BackendError, ConfigError

from . import activation, bringup
from .axia80 import BiasCommand, BiasPhase, Calibration
from .cia402 import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_QUICK_STOP,
    CW_SWITCH_ON,
    State,
    decode_state,
)
from .config import EtherCATConfig, load_ethercat_config
from .faults import drive_cause, gripper_cause, sensor_cause, wkc_cause
from .image import ProcessImage

log = logging.getLogger(__name__)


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
        self.loop_stall_s = cfg.loop_stall_s  # the rig's wall-clock gap limit (pipebolt.rig)
        self.state = BackendState.UNCONFIGURED
        self.t = 0.0
        self.fault = ""
        self.fault_kind = FaultKind.SENSOR
        self.warnings: list[str] = []
        self.timings: dict[str, float] = {}  # bring-up durations [s]
        self.img = ProcessImage(cfg, round(cfg.frame_timeout_s * 1e6))
        self._master_factory = master_factory
        self._dq_max = np.asarray(velocity_limit, dtype=float) * self.dt
        self._target_rad = np.zeros(n)
        self._hold_at = [0] * n  # targets a 'hold' fault reaction keeps [counts]
        self._bias = BiasCommand()
        self._grip_closed = True  # the gripper command (the bolt is held at start)
        self._grip_t = 0.0  # robot time of the last change of that command [s]
        self._bad_cycles = 0  # in a row with the working counter low or no frame
        self._next_t = 0.0
        self.wkc_errors = 0  # cycles with the working counter below expected (frame came back)
        self.frames_lost = 0  # cycles with no frame back
        self.bad_frames: deque[tuple[int, int]] = deque(maxlen=64)  # (cycle, wkc), diagnostics
        self.emergencies: deque[str] = deque(maxlen=64)  # CoE emergencies seen in SDO traffic

    # ---- what tests, the bench and /status read --------------------------------------------
    @property
    def q(self) -> np.ndarray:
        return self.img.q

    @property
    def calibration(self) -> Calibration | None:
        return self.img.calibration

    @property
    def expected_wkc(self) -> int:
        return self.img.expected_wkc

    @property
    def cycles(self) -> int:
        return self.img.cycles

    def bus_stats(self) -> dict:
        """The process-data counters GET /api/v1/status reports under `bus` (plain numbers,
        safe to read from another thread)."""
        return {
            "interface": self.ifname,
            "cycles": self.img.cycles,
            "expected_wkc": self.img.expected_wkc,
            "last_wkc": self.img.last_wkc,
            "wkc_errors": self.wkc_errors,
            "frames_lost": self.frames_lost,
            "open_to_op_s": self.timings.get("open_to_op_s"),
            "enable_s": self.timings.get("enable_s"),
            "gripper": None
            if self.cfg.gripper is None
            else {
                "commanded_closed": self._grip_closed,
                "valve_on": self.img.valve_on,
                "sensor_closed": self.img.gripper_closed,
            },
        }

    @property
    def last_wkc(self) -> int:
        return self.img.last_wkc

    @property
    def bias_busy(self) -> bool:
        return self._bias.busy

    @property
    def dc_time_ns(self) -> int:
        """The distributed clock (ns) from the last frame; 0 without DC."""
        return self.img.m.dc_time if self.img.m is not None and self.cfg.dc else 0

    def slave_states(self) -> list[bringup.SlaveInfo]:
        """Every slave's identity, AL state and AL status code (register reads, no SDO); call
        it from the thread that runs the cycle, between a read() and a write() or outside."""
        if self.img.m is None:
            raise BackendError("slave_states() needs a configured backend")
        return bringup.slave_infos(self.img.m)

    # ---- lifecycle -------------------------------------------------------------------------
    def configure(self) -> None:
        """open, scan, identity check, PO2SO PDO mapping, optional DC, SAFE-OP, SDO reads,
        OP (bringup.py); the drives stay disabled with their targets at the actual position."""
        if self.state not in (BackendState.UNCONFIGURED, BackendState.INACTIVE):
            raise BackendError(
                f"configure() needs state unconfigured or inactive, not {self.state.value}"
            )
        self._close_master()
        t0 = time.perf_counter()
        m = bringup.open_master(self.ifname, self._master_factory)
        try:
            bringup.discover(m, self.ifname)
            bringup.check_identities(bringup.slave_infos(m), self.cfg)
            self.timings["scan_s"] = time.perf_counter() - t0
            bringup.map_process_data(m, self.cfg, self.emergencies.append)
            calibration = bringup.read_sensor_calibration(m, self.cfg)
            self.warnings = bringup.check_drive_scaling(m, self.cfg)
            self.img.attach(m, calibration)
            self.img.exchange_holding(CW_DISABLE_VOLTAGE)  # targets = actual before OP
            bringup.request_op(m, self.img.timeout_us)
        except BaseException:
            self.img.detach()
            m.close()
            raise
        self.img.in_flight = False  # request_op exchanged its own frames
        self.img.exchange_holding(CW_DISABLE_VOLTAGE)
        self.timings["open_to_op_s"] = time.perf_counter() - t0
        self.t = 0.0
        self.state = BackendState.INACTIVE

    def activate(self) -> None:
        """CiA 402 enable of every drive (fault reset, shutdown, switch on, enable operation)
        with the target held at the actual position; after a fault, first the recovery."""
        if self.state not in (BackendState.INACTIVE, BackendState.FAULT):
            raise BackendError(f"activate() needs state inactive or fault, not {self.state.value}")
        t0 = time.perf_counter()
        activation.recover(self.img, self.cfg, self._pace)
        activation.enable(self.img, self.cfg, self._pace)
        self.fault = ""
        self._bad_cycles = 0
        self._grip_t = self.t  # the gripper's sensor gets its follow time again
        self.img.stale.reset()
        self._target_rad[:] = self.img.q
        self._bias = BiasCommand()
        self.timings["enable_s"] = time.perf_counter() - t0
        self.state = BackendState.ACTIVE

    def deactivate(self) -> None:
        """Disable operation (the drives hold, with their brakes per 0x605C): switched on."""
        if self.state != BackendState.ACTIVE:
            return
        for _ in range(max(1, round(self.cfg.enable_step_timeout_s / self.dt))):
            self.img.exchange_holding(CW_SWITCH_ON)
            if all(decode_state(sw) == State.SWITCHED_ON for sw in self.img.sw):
                break
            self._pace()
        self.state = BackendState.INACTIVE

    def close(self) -> None:
        if self.img.m is not None:
            try:
                for _ in range(3):
                    self.img.exchange_holding(CW_DISABLE_VOLTAGE)
                self.img.receive()
                self.img.m.state = pysoem.INIT_STATE
                self.img.m.write_state()
            except Exception as exc:  # closing must not fail on a dead bus
                log.warning("EtherCAT close: %s", exc)
        self._close_master()
        self.state = BackendState.CLOSED

    def bias_sensor(self) -> None:
        """Tare the Axia80 (its own bias command): Control 1 bit 0 for 2 cycles, then cleared,
        done when the busy bit is clear. Runs in the next write()s; see `bias_busy`."""
        if self.img.sensor_pos is None:
            raise BackendError("bias_sensor(): no ft_sensor slave in the EtherCAT config")
        if self.state != BackendState.ACTIVE:
            raise BackendError(f"bias_sensor() needs state active, not {self.state.value}")
        self._bias.request()

    # ---- cycle -----------------------------------------------------------------------------
    def read(self) -> Measurement:
        if self.state not in (BackendState.ACTIVE, BackendState.FAULT):
            raise BackendError(f"read() needs state active, not {self.state.value}")
        img = self.img
        wkc = img.receive()
        if wkc >= img.expected_wkc:
            self._bad_cycles = 0
            img.decode()
            if self.state == BackendState.ACTIVE:
                self._check(*self._input_cause())
        else:
            img.fresh = False
            self._bad_cycles += 1
            self.bad_frames.append((img.cycles, wkc))
            if self.state == BackendState.ACTIVE:
                self._check(self._wkc_cause(wkc), FaultKind.BUS)
        ok = self.state == BackendState.ACTIVE
        g = self.cfg.gripper
        force = math.nan
        if g is not None and g.holding_force_N is not None and img.gripper_closed:
            force = g.holding_force_N
        return Measurement(
            t=self.t,
            q=img.q.copy(),
            dq=img.dq.copy(),
            wrench_raw=img.wrench_raw,
            wrench_fresh=img.fresh and ok,
            ok=ok,
            fault=self.fault,
            fault_kind=self.fault_kind,
            gripper_closed=img.gripper_closed,
            gripper_force_N=force,
        )

    def grip(self, closed: bool) -> None:
        """Close (hold the bolt) or open the gripper: its valve output (config [gripper]) in
        the next frame; read() reports gripper_closed from its closed sensor."""
        g = self.cfg.gripper
        if g is None:
            raise BackendError(
                f"grip(closed={bool(closed)}): the EtherCAT cell has no gripper: "
                "config/ethercat.toml has no [gripper] section. Add a digital output terminal "
                "(role = 'digital_out', e.g. an EL2008) for the valve and a digital input "
                "(role = 'digital_in', e.g. an EL1008) for the closed sensor to [[slaves]], "
                "then [gripper] with valve, valve_channel, closed_sensor, "
                "closed_sensor_channel (docs/ethercat.md, 'The gripper'); or use "
                "screw.mode = 'one_turn' (the bolt stays gripped) or the simulator"
            )
        closed = bool(closed)
        if closed != self._grip_closed:
            self._grip_closed, self._grip_t = closed, self.t
        self.img.pack_valve(g.valve_bit(closed))

    @property
    def gripper_commanded_closed(self) -> bool:
        return self._grip_closed

    def write(self, q_cmd: np.ndarray) -> None:
        if self.state not in (BackendState.ACTIVE, BackendState.FAULT):
            raise BackendError(f"write() needs state active, not {self.state.value}")
        img = self.img
        error = ""
        if self.state == BackendState.ACTIVE and self._bad_cycles == 0:
            error = self._step_targets(q_cmd)
        if self.state == BackendState.ACTIVE:  # (a short frame: the targets hold this cycle)
            img.pack_drives(CW_ENABLE_OPERATION)
            img.pack_sensor(self._bias.control1(img.status))
            if self._bias.phase == BiasPhase.FAILED:
                self._bias.phase = BiasPhase.IDLE
                log.warning("Axia80 bias: the busy bit did not clear (status 0x%08X)", img.status)
        elif self.cfg.fault_reaction == "hold":
            img.pack_drives(CW_ENABLE_OPERATION, self._hold_at)
            img.pack_sensor(0)
        else:
            img.hold_actual()
            img.pack_drives(CW_QUICK_STOP)
            img.pack_sensor(0)
        img.send()
        self.t += self.dt
        if error:
            raise BackendError(error)

    # ---- faults ----------------------------------------------------------------------------
    def _input_cause(self) -> tuple[str, FaultKind]:
        img, bound = self.img, self.cfg.following_error_rad
        for k, j in enumerate(self.cfg.joints):
            per_rad = img.scale.per_rad[k]
            cause = drive_cause(j.name, img.sw[k], img.err[k], img.ferr[k], per_rad, bound)
            if cause:
                return cause, FaultKind.DRIVE
        if img.sensor_pos is not None:
            cause = sensor_cause(img.status, img.stale, img.counter)
            if cause:
                return cause, FaultKind.SENSOR
        g = self.cfg.gripper
        if g is not None:
            since = self.t - self._grip_t
            cause = gripper_cause(self._grip_closed, img.gripper_closed, since, g.follow_timeout_s)
            if cause:
                return cause, FaultKind.GRIPPER
        return "", FaultKind.SENSOR

    def _wkc_cause(self, wkc: int) -> str:
        if wkc >= 0:
            self.wkc_errors += 1
            report = bringup.state_report(self.img.m)  # a slave out of OP is named at once
        else:
            self.frames_lost += 1
            report = []
        limit = self.cfg.wkc_error_cycles
        return wkc_cause(wkc, self.img.expected_wkc, self._bad_cycles, limit, report)

    def _check(self, cause: str, kind: FaultKind = FaultKind.DRIVE) -> None:
        """Enter FAULT on a cause (the default kind: a target the drives cannot be given)."""
        if cause:
            self.fault, self.fault_kind = cause, kind
            self.state = BackendState.FAULT
            self._hold_at = list(self.img.target)
            log.error("EtherCAT fault: %s", cause)

    def _step_targets(self, q_cmd: np.ndarray) -> str:
        """Move the targets towards q_cmd by at most velocity_limit * dt per joint."""
        q_cmd = np.asarray(q_cmd, dtype=float)
        if q_cmd.shape != self._target_rad.shape or not np.all(np.isfinite(q_cmd)):
            cause = f"q_cmd must be {len(self._target_rad)} finite numbers, got {q_cmd!r}"
            self._check(cause)
            return cause
        self._target_rad += np.clip(q_cmd - self._target_rad, -self._dq_max, self._dq_max)
        try:
            self.img.target = self.img.scale.to_counts(self._target_rad)
        except ValueError as exc:
            self._check(str(exc))
            return str(exc)
        return ""

    # ---- helpers ---------------------------------------------------------------------------
    def _pace(self) -> None:
        """Cycles the backend runs itself (enable, recovery) keep the bus period."""
        now = time.perf_counter()
        t = self._next_t + self.dt if now - self._next_t < 2 * self.dt else now + self.dt
        self._next_t = t
        if t > now:
            time.sleep(t - now)

    def _close_master(self) -> None:
        m = self.img.m
        self.img.detach()
        if m is not None:
            m.close()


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
