"""CiA 402 codec and the per-drive enable driver, on statusword/controlword byte vectors.

The statuswords are the values a CiA 402 drive reports in each state (bit 9 remote set, bit 4
voltage enabled where the state has it), as 2 little-endian bytes of TxPDO 0x1A00.
"""

import struct

import pytest

from backends.ethercat import cia402
from backends.ethercat.cia402 import EnableError, Enabler, State, decode_state

U16 = struct.Struct("<H")

SW = {  # state -> statusword bytes as received
    State.NOT_READY_TO_SWITCH_ON: b"\x00\x02",
    State.SWITCH_ON_DISABLED: b"\x50\x02",
    State.READY_TO_SWITCH_ON: b"\x31\x02",
    State.SWITCHED_ON: b"\x33\x02",
    State.OPERATION_ENABLED: b"\x37\x16",  # + bit 12 (follows the command) + bit 10
    State.QUICK_STOP_ACTIVE: b"\x17\x02",
    State.FAULT_REACTION_ACTIVE: b"\x1f\x02",
    State.FAULT: b"\x18\x02",
}


@pytest.mark.parametrize("state", list(SW))
def test_decode_state(state):
    assert decode_state(U16.unpack(SW[state])[0]) == state


def test_decode_ignores_warning_and_manufacturer_bits():
    assert decode_state(0xC0B7) == State.OPERATION_ENABLED  # warning bit 7, bits 14-15
    assert decode_state(0x0050 | 0x0080) == State.SWITCH_ON_DISABLED
    assert decode_state(0x0001) == State.UNKNOWN


def sw(state):
    return U16.unpack(SW[state])[0]


def test_walk_from_switch_on_disabled_to_operation_enabled():
    """The recorded walk: each cycle the statusword in, the controlword bytes out."""
    e = Enabler(step_timeout_cycles=50)
    walk = [
        (State.SWITCH_ON_DISABLED, 8, b"\x06\x00"),  # shutdown
        (State.READY_TO_SWITCH_ON, 8, b"\x07\x00"),  # switch on
        (State.SWITCHED_ON, 0, b"\x07\x00"),  # 0x6061 not yet 8: keep switched on
        (State.SWITCHED_ON, 8, b"\x0f\x00"),  # enable operation
        (State.OPERATION_ENABLED, 8, b"\x0f\x00"),
    ]
    for state, mode, cw in walk:
        assert U16.pack(e.step(sw(state), mode)) == cw
    assert e.done


def test_fault_reset_is_a_rising_edge_of_bit_7():
    e = Enabler(step_timeout_cycles=50, reset_tries=2, reset_high_cycles=3)
    out = [e.step(sw(State.FAULT), 8) for _ in range(4)]
    assert out == [0x0000, 0x0080, 0x0080, 0x0080]  # low one cycle, then high
    assert e.resets == 1
    # the fault stays: a second edge (low again, then high)
    assert [e.step(sw(State.FAULT), 8) for _ in range(2)] == [0x0000, 0x0080]
    assert e.resets == 2
    # the drive resets: switch on disabled -> shutdown (bit 7 drops)
    assert e.step(sw(State.SWITCH_ON_DISABLED), 8) == cia402.CW_SHUTDOWN


def test_fault_that_stays_raises_after_the_tries():
    e = Enabler(step_timeout_cycles=50, reset_tries=2, reset_high_cycles=2)
    with pytest.raises(EnableError, match=r"fault persists after 2 fault reset edges .*0x0218"):
        for _ in range(20):
            e.step(sw(State.FAULT), 8)


def test_quick_stop_active_goes_back_through_disable_voltage():
    e = Enabler(step_timeout_cycles=50)
    assert e.step(sw(State.QUICK_STOP_ACTIVE), 8) == cia402.CW_DISABLE_VOLTAGE
    assert e.step(sw(State.SWITCH_ON_DISABLED), 8) == cia402.CW_SHUTDOWN


def test_each_step_is_time_boxed():
    e = Enabler(step_timeout_cycles=5)
    with pytest.raises(EnableError, match=r"stuck in 'ready to switch on' for 6 cycles .*0x0231"):
        for _ in range(10):
            e.step(sw(State.READY_TO_SWITCH_ON), 8)


def test_mode_display_named_when_it_never_follows():
    e = Enabler(step_timeout_cycles=3)
    with pytest.raises(EnableError, match=r"0x6061 = 0, expected 8"):
        for _ in range(10):
            e.step(sw(State.SWITCHED_ON), 0)


def test_quick_stop_and_disable_voltage_words():
    assert U16.pack(cia402.CW_QUICK_STOP) == b"\x02\x00"
    assert U16.pack(cia402.CW_DISABLE_VOLTAGE) == b"\x00\x00"
    # quick stop is bit 2 low with bit 1 (enable voltage) high: from operation enabled
    assert cia402.CW_QUICK_STOP & 0x0004 == 0 and cia402.CW_QUICK_STOP & 0x0002
