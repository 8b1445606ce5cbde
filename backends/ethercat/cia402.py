"""CiA 402 drive profile: the statusword decoded into the drive's state (the ros_canopen masks),
the controlword commands, and `Enabler`, the per-drive driver that walks a drive from any state
to Operation enabled one controlword per cycle, each step time-boxed.

Pure: the caller feeds the statusword it received and sends the controlword it gets back.
"""

from __future__ import annotations

import enum

# controlword 0x6040 commands (transitions of the CiA 402 state machine in the comments)
CW_DISABLE_VOLTAGE = 0x0000  # 7, 9, 10, 12 -> switch on disabled
CW_QUICK_STOP = 0x0002  # 11 operation enabled -> quick stop active (bit 2 is active low)
CW_SHUTDOWN = 0x0006  # 2, 6, 8 -> ready to switch on
CW_SWITCH_ON = 0x0007  # 3 ready to switch on -> switched on; 5 (disable operation)
CW_ENABLE_OPERATION = 0x000F  # 4 switched on -> operation enabled
CW_FAULT_RESET = 0x0080  # 15 fault -> switch on disabled, on the rising edge of bit 7

SW_FAULT = 0x0008
SW_WARNING = 0x0080
SW_INTERNAL_LIMIT = 0x0800


# The emulated drive (backends/vbus/cia402_state.py) has its own State and statusword patterns
# on purpose: an emulator that reused this decoder could not catch a decoding bug here.
class State(enum.Enum):
    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"
    UNKNOWN = "unknown"


# (mask, value, state) as ros_canopen State402::read tests them
_STATES = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)


def decode_state(statusword: int) -> State:
    for mask, value, state in _STATES:
        if statusword & mask == value:
            return state
    return State.UNKNOWN


def is_fault(statusword: int) -> bool:
    return decode_state(statusword) in (State.FAULT, State.FAULT_REACTION_ACTIVE)


# the next controlword towards operation enabled, from each state that needs no bookkeeping
_TOWARDS_ENABLED = {
    State.NOT_READY_TO_SWITCH_ON: CW_DISABLE_VOLTAGE,  # transition 1 happens on its own
    State.SWITCH_ON_DISABLED: CW_SHUTDOWN,
    State.READY_TO_SWITCH_ON: CW_SWITCH_ON,
    State.SWITCHED_ON: CW_ENABLE_OPERATION,
    State.OPERATION_ENABLED: CW_ENABLE_OPERATION,
    State.QUICK_STOP_ACTIVE: CW_DISABLE_VOLTAGE,  # 12: back to switch on disabled, then up
    State.FAULT_REACTION_ACTIVE: CW_DISABLE_VOLTAGE,  # 14 happens on its own
    State.UNKNOWN: CW_DISABLE_VOLTAGE,
}


class EnableError(RuntimeError):
    """A drive did not reach operation enabled; the message says where it stuck."""


class Enabler:
    """Walks one drive to Operation enabled, one controlword per cycle.

    Fault: bit 7 low for `reset_low_cycles`, then high for up to `reset_high_cycles` (the
    rising edge resets), at most `reset_tries` edges. Every other state may last at most
    `step_timeout_cycles` before `step` raises EnableError. Operation is only enabled once the
    modes of operation display shows `mode` (CSP), so the drive cannot start in another mode.
    """

    def __init__(
        self,
        step_timeout_cycles: int,
        reset_tries: int = 3,
        mode: int = 8,
        reset_low_cycles: int = 1,
        reset_high_cycles: int = 10,
    ):
        self.step_timeout_cycles = step_timeout_cycles
        self.reset_tries = reset_tries
        self.mode = mode
        self.reset_low_cycles = reset_low_cycles
        self.reset_high_cycles = reset_high_cycles
        self.restart()

    def restart(self) -> None:
        self.state = State.UNKNOWN
        self.cycles_in_state = 0
        self.resets = 0  # rising edges of bit 7 sent
        self._reset_phase = 0  # cycles into the current reset edge (low then high)
        self.done = False

    def step(self, statusword: int, mode_display: int) -> int:
        """The controlword for this cycle, given this cycle's statusword and 0x6061."""
        state = decode_state(statusword)
        if state == self.state:
            self.cycles_in_state += 1
        else:
            self.state, self.cycles_in_state = state, 0
            self._reset_phase = 0
        self.done = state == State.OPERATION_ENABLED
        if state == State.FAULT:
            return self._fault_reset(statusword)
        if self.cycles_in_state > self.step_timeout_cycles:
            raise EnableError(
                f"stuck in '{state.value}' for {self.cycles_in_state} cycles "
                f"(statusword 0x{statusword:04X}{self._mode_hint(state, mode_display)})"
            )
        if state == State.SWITCHED_ON and mode_display != self.mode:
            return CW_SWITCH_ON  # wait for 0x6061 to follow 0x6060 before enabling
        return _TOWARDS_ENABLED[state]

    def _fault_reset(self, statusword: int) -> int:
        low, high = self.reset_low_cycles, self.reset_high_cycles
        if self._reset_phase >= low + high:  # this edge did not clear the fault: another one
            self._reset_phase = 0
        if self._reset_phase == low:
            if self.resets >= self.reset_tries:
                raise EnableError(
                    f"fault persists after {self.resets} fault reset edges "
                    f"(statusword 0x{statusword:04X})"
                )
            self.resets += 1
        self._reset_phase += 1
        return CW_DISABLE_VOLTAGE if self._reset_phase <= low else CW_FAULT_RESET

    def _mode_hint(self, state: State, mode_display: int) -> str:
        if state == State.SWITCHED_ON and mode_display != self.mode:
            return f", modes of operation display 0x6061 = {mode_display}, expected {self.mode}"
        return ""
