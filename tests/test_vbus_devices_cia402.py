"""The emulated CiA 402 drive (backends/vbus/cia402_drive.py): every transition of the device
control state machine, driven through the drive's real process image with recorded
controlword / statusword byte vectors. An ideal motor (position = command) stands in for the
simulator here; the simulator coupling is tested in test_vbus_devices_plant.py."""

from __future__ import annotations

import itertools
import struct

import pytest

from backends.vbus.cia402_drive import Cia402Drive
from backends.vbus.cia402_state import State, next_state
from backends.vbus.od import OP, SAFE_OP

OUT = struct.Struct("<HiihbB")  # RxPDO 0x1600
IN = struct.Struct("<HiihbBHi")  # TxPDO 0x1A00

S = State


class Bench:
    """A drive in OP on an ideal motor; `cycle(cw, target)` runs one bus cycle on bytes."""

    def __init__(self, position: int = 1000, **kw):
        self.d = Cia402Drive("a1", **kw)
        self.d.power_on(position)
        self.d.set_al_state(OP)
        self.emergencies: list[tuple[int, int, bytes]] = []
        self.d.emergency = lambda code, reg, data: self.emergencies.append((code, reg, data))
        self.position = position
        self.velocity = 0

    def cycle(self, cw: int, target: int | None = None, mode: int = 8) -> bytes:
        tgt = self.position if target is None else target
        self.d.apply_outputs(OUT.pack(cw, tgt, 0, 0, mode, 0))
        cmd = round(self.d.command())
        self.velocity = round((cmd - self.position) / self.d.dt)
        self.position = cmd
        self.d.feedback(self.position, self.velocity)
        buf = bytearray(IN.size)
        self.d.pack_inputs(buf)
        return bytes(buf)

    def sw(self, cw: int, target: int | None = None) -> int:
        return IN.unpack(self.cycle(cw, target))[0]

    def enable(self) -> None:
        for cw in (0x0000, 0x0006, 0x0007, 0x000F):
            self.cycle(cw)
        assert self.d.state == S.OPERATION_ENABLED


# (controlword bytes sent, statusword bytes back): the enable sequence in CSP, recorded
ENABLE_VECTORS = [
    (b"\x00\x00", b"\x40\x02"),  # switch on disabled (+ remote)
    (b"\x06\x00", b"\x31\x02"),  # ready to switch on (+ voltage enabled)
    (b"\x07\x00", b"\x33\x02"),  # switched on
    (b"\x0f\x00", b"\x37\x16"),  # operation enabled, follows the command, target reached
]


def test_enable_sequence_byte_vectors():
    b = Bench()
    for cw_bytes, sw_bytes in ENABLE_VECTORS:
        (cw,) = struct.unpack("<H", cw_bytes)
        inputs = b.cycle(cw)
        assert inputs[:2] == sw_bytes, f"cw {cw_bytes.hex()}: sw {inputs[:2].hex()}"
    _sw, pos, vel, torque, mode, _, err, fe = IN.unpack(inputs)
    assert (pos, vel, torque, mode, err, fe) == (1000, 0, 0, 8, 0, 0)


def test_state_patterns_decode_with_the_standard_masks():
    """ethercat.md section 2 decoding table (ros_canopen masks) on the drive's statuswords."""
    b = Bench()
    b.cycle(0)
    assert b.sw(0) & 0x4F == 0x40
    assert b.sw(0x06) & 0x6F == 0x21
    assert b.sw(0x07) & 0x6F == 0x23
    assert b.sw(0x0F) & 0x6F == 0x27
    b.d.od[0x605A] = 6
    assert b.sw(0x02) & 0x6F == 0x07  # quick stop active
    b.d.inject_fault(0x2310)
    assert b.sw(0x02) & 0x4F == 0x0F  # fault reaction active
    assert b.sw(0x02) & 0x4F == 0x08  # fault


@pytest.mark.parametrize(
    "state, cw, option, standstill, expected",
    [
        (S.NOT_READY, 0x0000, 2, False, (S.SWITCH_ON_DISABLED, 1)),
        (S.SWITCH_ON_DISABLED, 0x0006, 2, False, (S.READY_TO_SWITCH_ON, 2)),
        (S.SWITCH_ON_DISABLED, 0x000F, 2, False, (S.SWITCH_ON_DISABLED, 0)),
        (S.READY_TO_SWITCH_ON, 0x0007, 2, False, (S.SWITCHED_ON, 3)),
        (S.READY_TO_SWITCH_ON, 0x000F, 2, False, (S.SWITCHED_ON, 3)),
        (S.SWITCHED_ON, 0x000F, 2, False, (S.OPERATION_ENABLED, 4)),
        (S.OPERATION_ENABLED, 0x0007, 2, False, (S.SWITCHED_ON, 5)),
        (S.SWITCHED_ON, 0x0006, 2, False, (S.READY_TO_SWITCH_ON, 6)),
        (S.READY_TO_SWITCH_ON, 0x0000, 2, False, (S.SWITCH_ON_DISABLED, 7)),
        (S.READY_TO_SWITCH_ON, 0x0002, 2, False, (S.SWITCH_ON_DISABLED, 7)),
        (S.OPERATION_ENABLED, 0x0006, 2, False, (S.READY_TO_SWITCH_ON, 8)),
        (S.OPERATION_ENABLED, 0x0000, 2, False, (S.SWITCH_ON_DISABLED, 9)),
        (S.OPERATION_ENABLED, 0x0002, 0, False, (S.SWITCH_ON_DISABLED, 9)),
        (S.SWITCHED_ON, 0x0000, 2, False, (S.SWITCH_ON_DISABLED, 10)),
        (S.SWITCHED_ON, 0x0002, 2, False, (S.SWITCH_ON_DISABLED, 10)),
        (S.OPERATION_ENABLED, 0x0002, 2, False, (S.QUICK_STOP_ACTIVE, 11)),
        (S.QUICK_STOP_ACTIVE, 0x0002, 2, False, (S.QUICK_STOP_ACTIVE, 0)),
        (S.QUICK_STOP_ACTIVE, 0x0002, 2, True, (S.SWITCH_ON_DISABLED, 12)),
        (S.QUICK_STOP_ACTIVE, 0x0000, 6, False, (S.SWITCH_ON_DISABLED, 12)),
        (S.QUICK_STOP_ACTIVE, 0x0002, 6, True, (S.QUICK_STOP_ACTIVE, 0)),
        (S.FAULT_REACTION_ACTIVE, 0x0000, 2, False, (S.FAULT, 14)),
        (S.QUICK_STOP_ACTIVE, 0x000F, 6, True, (S.OPERATION_ENABLED, 16)),
        (S.QUICK_STOP_ACTIVE, 0x000F, 2, False, (S.QUICK_STOP_ACTIVE, 0)),
    ],
)
def test_transition_table(state, cw, option, standstill, expected):
    assert next_state(state, cw, 0, option, standstill) == expected


def test_fault_reset_needs_a_rising_edge():
    assert next_state(S.FAULT, 0x0080, 0x0080, 2, False) == (S.FAULT, 0)
    assert next_state(S.FAULT, 0x0080, 0x0000, 2, False) == (S.SWITCH_ON_DISABLED, 15)
    assert next_state(S.FAULT, 0x0000, 0x0080, 2, False) == (S.FAULT, 0)


def test_injected_fault_code_emergency_and_reset():
    b = Bench()
    b.enable()
    b.d.inject_fault(0x2310)
    sw = b.sw(0x0F)
    assert sw & 0x4F == 0x0F and b.d.last_transition == 13  # fault reaction active
    inputs = b.cycle(0x0F)
    sw, *_, err, _fe = IN.unpack(inputs)
    assert sw & 0x4F == 0x08 and err == 0x2310 and b.d.od[0x603F] == 0x2310
    assert b.emergencies == [(0x2310, 0x03, bytes(5))]  # generic + current
    assert b.d.od[0x1001] == 0x03
    assert b.sw(0x80) & 0x4F == 0x40  # 0x0F -> 0x80 is a rising edge of bit 7: reset
    # bit 7 already high when the fault comes does not reset; low then high does
    b2 = Bench()
    b2.enable()
    b2.d.inject_fault(0x3210)
    b2.cycle(0x80)
    b2.cycle(0x80)  # fault reaction -> fault, bit 7 held high since before the fault
    assert b2.d.state == S.FAULT
    b2.cycle(0x80)
    assert b2.d.state == S.FAULT, "a held bit 7 must not reset"
    b2.cycle(0x00)
    assert b2.sw(0x80) & 0x4F == 0x40 and b2.d.od[0x603F] == 0
    b2.enable()


def test_fault_holds_the_position():
    b = Bench()
    b.enable()
    b.cycle(0x0F, 1500)
    b.d.inject_fault(0x4310)
    for _ in range(5):
        b.cycle(0x0F, 9000)  # targets are ignored in fault
    assert b.position == 1500


def test_csp_follows_target_only_in_mode_8():
    b = Bench()
    b.enable()
    b.cycle(0x0F, 1200)
    assert b.position == 1200
    inputs = b.cycle(0x0F, 1300, mode=9)  # CSV: supported, but the emulator only moves in CSP
    assert IN.unpack(inputs)[4] == 9 and b.position == 1200
    b.cycle(0x0F, 1400, mode=1)  # unsupported mode: display keeps the last valid one
    assert b.d.od[0x6061] == 9
    b.cycle(0x0F, 1400)
    assert b.position == 1400 and b.d.od[0x6061] == 8


def test_quick_stop_ramps_down_then_switch_on_disabled():
    b = Bench(position=0, quick_stop_decel=1_000_000)  # counts/s^2
    b.enable()
    for k in range(1, 51):  # ramp up to 2000 counts per cycle = 2e6 counts/s
        b.cycle(0x0F, b.position + 40 * k)
    assert b.velocity == 2_000_000
    sw = b.sw(0x0002)
    assert sw & 0x6F == 0x07
    positions = [b.position]
    while b.d.state == S.QUICK_STOP_ACTIVE:
        b.cycle(0x0002, 10**8)  # the target no longer matters
        positions.append(b.position)
    steps = [p1 - p0 for p0, p1 in itertools.pairwise(positions)]
    assert all(s1 <= s0 for s0, s1 in itertools.pairwise(steps)), "monotone ramp"
    # 2e6 counts/s at 1e6 counts/s^2: about 2 s to stop, about 2e6 counts travelled
    assert 1900 <= len(steps) <= 2100
    assert 1.9e6 <= positions[-1] - positions[0] <= 2.1e6
    assert b.d.state == S.SWITCH_ON_DISABLED
    stop = b.position
    b.cycle(0x0002)
    assert b.position == stop


def test_quick_stop_option_6_stays_and_reenables():
    b = Bench()
    b.d.od.download(0x605A, 0, struct.pack("<h", 6))
    b.enable()
    for _ in range(3):
        assert b.sw(0x0002) & 0x6F == 0x07
    assert b.sw(0x000F) & 0x6F == 0x27 and b.d.last_transition == 16


def test_following_error_faults_with_8611():
    b = Bench()
    b.d.od[0x6065] = 5000  # window [counts]
    b.d.od[0x6066] = 3  # time out [ms]
    b.enable()
    b.d.lag = 8000  # the motor stays 8000 counts behind
    inputs = b.cycle(0x0F)
    sw, _, _, _, _, _, _, fe = IN.unpack(inputs)
    assert fe == 8000 and sw & 0x2000  # following error bit
    for _ in range(4):
        b.cycle(0x0F)
    assert b.d.state in (S.FAULT_REACTION_ACTIVE, S.FAULT)
    assert b.d.od[0x603F] == 0x8611
    # window 0 switches the check off
    b2 = Bench()
    b2.d.od[0x6065] = 0
    b2.enable()
    b2.d.lag = 10**7
    for _ in range(50):
        b2.cycle(0x0F)
    assert b2.d.state == S.OPERATION_ENABLED


def test_outputs_ignored_outside_op_and_bus_loss_quick_stops():
    b = Bench()
    b.enable()
    b.d.set_al_state(SAFE_OP)
    b.cycle(0x0F, 5000)  # not applied: the drive sees quick stop and holds
    assert b.position == 1000
    assert (b.d.rx_controlword, b.d.rx_target) == (0x0F, 5000)  # but what was sent is known
    for _ in range(5):
        b.cycle(0x0F, 5000)
    assert b.d.state == S.SWITCH_ON_DISABLED  # 0x605A = 2: ramp, then switch on disabled
    b.d.set_al_state(OP)
    b.enable()
