"""An emulated CiA 402 servo drive (the Kollmorgen RGM joint module) in cyclic synchronous
position mode, working in encoder counts like the real one.

Per cycle the plant calls `command()` (state machine on the controlword the master wrote, then
the position the drive commands its motor to, in counts) and, after the physics step,
`feedback(position, velocity)` (actual values, following error check, statusword). The state
machine (pure, in cia402_state.py) follows ethercat.md section 2 (ros_canopen's table).

Modelled: every transition 0-16; fault reset on the rising edge of controlword bit 7; quick stop
per 0x605A (0 = disable at once, 1-4 = ramp with 0x6085 then switch on disabled, 5-8 = ramp and
stay in quick stop active); modes display 0x6061 following 0x6060; motion only in CSP (mode 8,
otherwise the drive holds); following error 0x60F4 checked against 0x6065 / 0x6066 -> fault
0x8611; injected faults with a 0x603F code and an emergency. Outside OP the outputs are not
applied and the drive behaves as if it had received quick stop (0x0002): a drive that loses
the bus ramps down and holds (communication loss reaction).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from fractions import Fraction

from .cia402_state import (
    CW_QUICK_STOP,
    POWERED,
    STATUS_PATTERN,
    SW_FOLLOWING_ERROR,
    SW_FOLLOWS_COMMAND,
    SW_REMOTE,
    SW_TARGET_REACHED,
    SW_VOLTAGE_ENABLED,
    S,
    State,
    error_register,
    next_state,
)
from .od import (
    OP,
    RX_ASSIGN,
    Access,
    DataType,
    Entry,
    ObjectDictionary,
    PdoDir,
    communication_objects,
    map_word,
    record,
    var,
)

KOLLMORGEN_VENDOR = 0x0000006A
RGM_PRODUCT = 0x00524D47  # unverified: the real RGM product code is not public
RGM_REVISION = 0x00010000
DEVICE_NAME = "RGM Joint Module"

CSP, CSV, CST = 8, 9, 10
SUPPORTED_MODES = 1 << (CSP - 1) | 1 << (CSV - 1) | 1 << (CST - 1)  # 0x380 (0x6502)
FOLLOWING_ERROR = 0x8611  # CiA 402 error code "following error"

RX_MAPPING = [
    map_word(0x6040, 0, 16),
    map_word(0x607A, 0, 32),
    map_word(0x60FF, 0, 32),
    map_word(0x6071, 0, 16),
    map_word(0x6060, 0, 8),
    map_word(0, 0, 8),
]
TX_MAPPING = [
    map_word(0x6041, 0, 16),
    map_word(0x6064, 0, 32),
    map_word(0x606C, 0, 32),
    map_word(0x6077, 0, 16),
    map_word(0x6061, 0, 8),
    map_word(0, 0, 8),
    map_word(0x603F, 0, 16),
    map_word(0x60F4, 0, 32),
]


def _mode_check(v: int) -> str | None:
    return None if v in (0, CSP, CSV, CST) else "supported modes are 8 (CSP), 9 (CSV), 10 (CST)"


def _qs_check(v: int) -> str | None:
    return None if 0 <= v <= 8 else "quick stop option codes are 0..8"


def drive_od(
    *,
    counts_per_rev: int,
    gear: Fraction,
    quick_stop_decel: int,
    serial: int,
    vendor: int = KOLLMORGEN_VENDOR,
    product: int = RGM_PRODUCT,
    revision: int = RGM_REVISION,
) -> ObjectDictionary:
    rw, rx, tx = Access.RW, PdoDir.RX, PdoDir.TX
    d = DataType
    comm = communication_objects(
        device_type=0x00020192,  # CiA 402 servo drive
        name=DEVICE_NAME,
        hw_version="B",
        sw_version="vbus 1.0",
        vendor=vendor,
        product=product,
        revision=revision,
        serial=serial,
        rx_pdos={0x1600: RX_MAPPING},
        tx_pdos={0x1A00: TX_MAPPING},
    )
    return ObjectDictionary(
        [
            *comm,
            var(0x1001, "error register", d.U8, pdo=tx),
            var(0x603F, "error code", d.U16, pdo=tx),
            var(0x6040, "controlword", d.U16, rw, pdo=rx),
            var(0x6041, "statusword", d.U16, pdo=tx),
            var(0x605A, "quick stop option code", d.I16, rw, 2, check=_qs_check),
            var(0x6060, "modes of operation", d.I8, rw, 0, pdo=rx, check=_mode_check),
            var(0x6061, "modes of operation display", d.I8, pdo=tx),
            var(0x6064, "position actual value", d.I32, pdo=tx),
            var(0x6065, "following error window", d.U32, rw, 0x00100000),
            var(0x6066, "following error time out", d.U16, rw, 10),
            var(0x606C, "velocity actual value", d.I32, pdo=tx),
            var(0x6071, "target torque", d.I16, rw, pdo=rx),
            var(0x6077, "torque actual value", d.I16, pdo=tx),
            var(0x607A, "target position", d.I32, rw, pdo=rx),
            var(0x6085, "quick stop deceleration", d.U32, rw, quick_stop_decel),
            record(
                0x608F,
                "position encoder resolution",
                {
                    1: Entry("encoder increments", d.U32, value=counts_per_rev),
                    2: Entry("motor revolutions", d.U32, value=1),
                },
            ),
            record(
                0x6091,
                "gear ratio",
                {
                    1: Entry("motor revolutions", d.U32, value=gear.numerator),
                    2: Entry("shaft revolutions", d.U32, value=gear.denominator),
                },
            ),
            var(0x60F4, "following error actual value", d.I32, pdo=tx),
            var(0x60FF, "target velocity", d.I32, rw, pdo=rx),
            var(0x6502, "supported drive modes", d.U32, value=SUPPORTED_MODES),
        ]
    )


class Cia402Drive:
    """One joint drive. Positions in encoder counts, velocities in counts/s, dt in [s]."""

    def __init__(
        self,
        name: str,
        *,
        counts_per_rev: int = 2**20,
        gear_ratio: float = 101.0,
        quick_stop_decel: int = 0,
        dt: float = 0.001,
        serial: int = 1,
        vendor: int = KOLLMORGEN_VENDOR,
        product: int = RGM_PRODUCT,
        revision: int = RGM_REVISION,
    ):
        self.name = name
        self.dt = dt
        gear = Fraction(gear_ratio).limit_denominator(1000)
        self.od = drive_od(
            counts_per_rev=counts_per_rev,
            gear=gear,
            quick_stop_decel=quick_stop_decel,
            serial=serial,
            vendor=vendor,
            product=product,
            revision=revision,
        )
        self.state = S.NOT_READY
        self.last_transition = 0
        self.emergency: Callable[[int, int, bytes], None] | None = None  # (code, reg, 5 B)
        self.cw = 0
        self._prev_cw = 0
        self.demand = 0.0  # position the drive commands its motor to [counts]
        self._qs_velocity = 0.0  # [counts/s]
        self._standstill = False
        self._pending_fault = 0  # injected code, raised at the next command()
        self._fe_cycles = 0
        self.lag = 0  # injected following error: the motor stays this far behind [counts]
        self.rx_controlword: int | None = None  # as last sent by the master, in any AL state
        self.rx_target: int | None = None
        self._rx_plan = None
        self._rx_pos: tuple[int | None, int | None] = (None, None)
        self._feedback(0, 0)

    def power_on(self, position: int) -> None:
        """The encoder's first reading [counts]: the drive holds there until enabled. Its
        self-test done (transitions 0 and 1), it waits in switch on disabled."""
        self.demand = float(position)
        self.state = S.SWITCH_ON_DISABLED
        self.last_transition = 1
        self._feedback(position, 0)

    # ---- bus side ---------------------------------------------------------------------------
    def set_al_state(self, state: int) -> None:
        self.od.al_state = state

    def apply_outputs(self, data, offset: int = 0) -> None:
        """SM2 bytes from the master (applied in OP only: safe outputs otherwise). What the
        master sent is kept in `rx_controlword` / `rx_target` either way (fault bookkeeping)."""
        values = self.od.unpack_outputs(data, offset, apply=self.od.al_state == OP)
        plan = self.od.plan(RX_ASSIGN)
        if plan is not self._rx_plan:
            self._rx_plan = plan
            self._rx_pos = (plan.position(0x6040), plan.position(0x607A))
        i_cw, i_target = self._rx_pos
        self.rx_controlword = values[i_cw] if i_cw is not None else None
        self.rx_target = values[i_target] if i_target is not None else None

    def pack_inputs(self, buf, offset: int = 0) -> None:
        self.od.pack_inputs(buf, offset)

    # ---- fault injection --------------------------------------------------------------------
    def inject_fault(self, code: int) -> None:
        """A drive fault with the given 0x603F code (e.g. 0x2310 over-current), latched until
        a fault reset (its cause is gone at once, like a transient)."""
        if not 0 < code <= 0xFFFF:
            raise ValueError(f"fault code must be 0x0001..0xFFFF, got {code:#x}")
        self._pending_fault = code

    @property
    def fault_pending(self) -> int:
        """An injected fault code not raised yet (no cycle ran since), else 0."""
        return self._pending_fault

    def clear_injection(self) -> None:
        """Drop the injected lag and a fault not raised yet (a raised fault stays latched)."""
        self.lag = 0
        self._pending_fault = 0

    # ---- cycle ------------------------------------------------------------------------------
    def command(self) -> float:
        """Run the state machine on this cycle's controlword; returns the motor command [counts]."""
        od = self.od
        cw = int(od[0x6040]) if od.al_state == OP else CW_QUICK_STOP
        mode = int(od[0x6060])
        if mode in (0, CSP, CSV, CST):
            od[0x6061] = mode
        if self._pending_fault and self.state not in (S.FAULT, S.FAULT_REACTION_ACTIVE):
            self._enter_fault(self._pending_fault)
        else:
            option = int(od[0x605A])
            new, tr = next_state(self.state, cw, self._prev_cw, option, self._standstill)
            if new != self.state:
                self._enter(new)
            self.last_transition = tr
        self._pending_fault = 0
        self._prev_cw = cw
        self.cw = cw
        if self.state == S.OPERATION_ENABLED:
            if od[0x6061] == CSP:
                self.demand = float(int(od[0x607A]))
            return self.demand - self.lag
        if self.state == S.QUICK_STOP_ACTIVE:
            self._ramp()
            return self.demand - self.lag
        return self.demand

    def _enter(self, new: State) -> None:
        if new == S.QUICK_STOP_ACTIVE:
            self._qs_velocity = float(int(self.od[0x606C]))
            self._standstill = self._qs_velocity == 0.0
        elif new == S.SWITCH_ON_DISABLED and self.state == S.FAULT:
            self.od[0x603F] = 0
            self.od[0x1001] = 0
        leaves_motion = self.state in (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE)
        if leaves_motion and new in (S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON, S.SWITCHED_ON):
            self.demand = float(int(self.od[0x6064]))  # brake at the actual position
        if new == S.OPERATION_ENABLED:
            self._fe_cycles = 0
        self.state = new

    def _ramp(self) -> None:
        """Quick stop: decelerate the command with 0x6085 to standstill, then hold."""
        v = self._qs_velocity
        dv = float(int(self.od[0x6085])) * self.dt
        v = 0.0 if dv == 0.0 or abs(v) <= dv else v - math.copysign(dv, v)
        self._qs_velocity = v
        self.demand += v * self.dt
        self._standstill = v == 0.0

    def _enter_fault(self, code: int) -> None:
        self.state = S.FAULT_REACTION_ACTIVE
        self.last_transition = 13
        self.demand = float(int(self.od[0x6064]))  # the fault reaction holds the position
        self.od[0x603F] = code
        reg = error_register(code)
        self.od[0x1001] = reg
        if self.emergency is not None:
            self.emergency(code, reg, bytes(5))

    def feedback(self, position: int, velocity: int) -> None:
        """Actual values after the physics step [counts, counts/s]."""
        self._feedback(position, velocity)
        od = self.od
        window = int(od[0x6065])
        fe = int(od[0x60F4])
        if self.state == S.OPERATION_ENABLED and 0 < window < 0xFFFFFFFF and abs(fe) > window:
            self._fe_cycles += 1
            if self._fe_cycles * self.dt * 1000.0 > int(od[0x6066]):
                self._pending_fault = FOLLOWING_ERROR
        else:
            self._fe_cycles = 0
        od[0x6041] = self.statusword()

    def _feedback(self, position: int, velocity: int) -> None:
        od = self.od
        od[0x6064] = _i32(position)
        od[0x606C] = _i32(velocity)
        od[0x60F4] = _i32(round(self.demand) - position)
        od[0x6041] = self.statusword()

    def statusword(self) -> int:
        sw = STATUS_PATTERN[self.state] | SW_REMOTE
        if self.state in POWERED:
            sw |= SW_VOLTAGE_ENABLED
        if self.state == S.OPERATION_ENABLED and self.od[0x6061] == CSP:
            sw |= SW_FOLLOWS_COMMAND
            window = int(self.od[0x6065])
            fe = abs(int(self.od[0x60F4]))
            if 0 < window < 0xFFFFFFFF and fe > window:
                sw |= SW_FOLLOWING_ERROR
            elif fe <= window // 16:
                sw |= SW_TARGET_REACHED
        return sw


def _i32(v: int) -> int:
    return max(-(1 << 31), min((1 << 31) - 1, int(v)))
