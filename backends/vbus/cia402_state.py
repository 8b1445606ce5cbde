"""The CiA 402 device control state machine (ethercat.md section 2, ros_canopen's table):
controlword commands, statusword patterns, and the pure transition function the emulated drive
runs every cycle. Faults (transitions 13, 14) are raised by the drive, not here."""

from __future__ import annotations

import enum

# controlword bits
CW_FAULT_RESET = 0x0080
CW_QUICK_STOP = 0x0002  # the command "quick stop": enable voltage set, quick stop (bit 2) low

# statusword bits beyond the state pattern
SW_VOLTAGE_ENABLED = 0x0010
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400
SW_FOLLOWS_COMMAND = 0x1000  # CSP: drive follows the command value
SW_FOLLOWING_ERROR = 0x2000  # CSP: following error


# Kept apart from the master's decoder (backends/ethercat/cia402.py) on purpose: the emulator
# writes these patterns from the CiA 402 table itself, so the master's decoding is tested
# against an independent encoding instead of against itself.
class State(enum.Enum):
    NOT_READY = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


S = State
STATUS_PATTERN = {
    S.NOT_READY: 0x0000,
    S.SWITCH_ON_DISABLED: 0x0040,
    S.READY_TO_SWITCH_ON: 0x0021,
    S.SWITCHED_ON: 0x0023,
    S.OPERATION_ENABLED: 0x0027,
    S.QUICK_STOP_ACTIVE: 0x0007,
    S.FAULT_REACTION_ACTIVE: 0x000F,
    S.FAULT: 0x0008,
}
POWERED = (S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE)


def _shutdown(cw: int) -> bool:
    return cw & 0x0087 == 0x0006


def _switch_on(cw: int) -> bool:  # 0x0007 or 0x000F (switch on + enable operation)
    return cw & 0x0087 == 0x0007


def _enable_operation(cw: int) -> bool:
    return cw & 0x008F == 0x000F


def _disable_operation(cw: int) -> bool:
    return cw & 0x008F == 0x0007


def _disable_voltage(cw: int) -> bool:
    return cw & 0x0082 == 0x0000


def _quick_stop(cw: int) -> bool:
    return cw & 0x0086 == 0x0002


def next_state(
    state: State, cw: int, prev_cw: int, quick_stop_option: int, standstill: bool
) -> tuple[State, int]:
    """One evaluation of the device control state machine: (new state, transition number or
    0 when it stays). `standstill`: a quick stop ramp has reached zero speed. Faults (13, 14)
    are raised by the drive itself, not here."""
    if state == S.NOT_READY:
        return S.SWITCH_ON_DISABLED, 1
    if state == S.SWITCH_ON_DISABLED:
        return (S.READY_TO_SWITCH_ON, 2) if _shutdown(cw) else (state, 0)
    if state == S.READY_TO_SWITCH_ON:
        if _disable_voltage(cw) or _quick_stop(cw):
            return S.SWITCH_ON_DISABLED, 7
        return (S.SWITCHED_ON, 3) if _switch_on(cw) else (state, 0)
    if state == S.SWITCHED_ON:
        if _disable_voltage(cw) or _quick_stop(cw):
            return S.SWITCH_ON_DISABLED, 10
        if _shutdown(cw):
            return S.READY_TO_SWITCH_ON, 6
        return (S.OPERATION_ENABLED, 4) if _enable_operation(cw) else (state, 0)
    if state == S.OPERATION_ENABLED:
        if _disable_voltage(cw):
            return S.SWITCH_ON_DISABLED, 9
        if _quick_stop(cw):
            return (
                (S.SWITCH_ON_DISABLED, 9)
                if quick_stop_option == 0
                else (
                    S.QUICK_STOP_ACTIVE,
                    11,
                )
            )
        if _shutdown(cw):
            return S.READY_TO_SWITCH_ON, 8
        return (S.SWITCHED_ON, 5) if _disable_operation(cw) else (state, 0)
    if state == S.QUICK_STOP_ACTIVE:
        if _disable_voltage(cw):
            return S.SWITCH_ON_DISABLED, 12
        if standstill and quick_stop_option <= 4:
            return S.SWITCH_ON_DISABLED, 12
        if standstill and _enable_operation(cw):
            return S.OPERATION_ENABLED, 16
        return state, 0
    if state == S.FAULT_REACTION_ACTIVE:
        return S.FAULT, 14
    # FAULT: reset on the rising edge of bit 7
    if cw & CW_FAULT_RESET and not prev_cw & CW_FAULT_RESET:
        return S.SWITCH_ON_DISABLED, 15
    return state, 0


def error_register(code: int) -> int:
    """0x1001 for a CiA 301 error code: bit 0 generic, 1 current, 2 voltage, 3 temperature,
    4 communication, 7 manufacturer (device profile errors count as generic)."""
    if code == 0:
        return 0
    group = {0x2: 0x02, 0x3: 0x04, 0x4: 0x08, 0x8: 0x10, 0xF: 0x80}.get(code >> 12, 0)
    return 0x01 | group
