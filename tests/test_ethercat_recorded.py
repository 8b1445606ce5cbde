"""The codecs and the CiA 402 / Axia80 drivers replayed on byte vectors RECORDED from the
virtual bus (tests/data/ethercat/record.py wrote vectors.json: drive 1, drive 3 and the
Axia80, every frame received (rx) and sent (tx) by the backend): what the pure code computes
from the recorded inputs must be the bytes the backend sent."""

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from backends.ethercat.axia80 import BiasCommand, Calibration, StaleDetector, status_is_error
from backends.ethercat.cia402 import Enabler, State, decode_state
from backends.ethercat.pdo import unpack_axia_inputs, unpack_drive_inputs

DATA = json.loads((Path(__file__).parent / "data/ethercat/vectors.json").read_text())
STEP_TIMEOUT = 500  # enable_step_timeout_s / cycle_s of config/ethercat.toml


def cycles(phase: str) -> list[tuple[dict, dict]]:
    """(rx, tx) pairs of a phase: the inputs of a cycle and the outputs sent after them."""
    ev = [e for e in DATA["events"] if e["phase"] == phase]
    pairs = []
    for a, b in itertools.pairwise(ev):
        if a["dir"] == "rx" and b["dir"] == "tx":
            pairs.append((a, b))
    assert pairs, f"no cycles recorded for {phase!r}"
    return pairs


def cw(tx: dict, pos: int) -> int:
    return int.from_bytes(bytes.fromhex(tx[str(pos)])[:2], "little")


def drive(rx: dict, pos: int):
    return unpack_drive_inputs(bytes.fromhex(rx[str(pos)]))


@pytest.mark.parametrize(("phase", "pos"), [("activate/enable", 1), ("recover/enable", 3)])
def test_enable_walk_replays_to_the_recorded_controlwords(phase, pos):
    """activate: switch on disabled -> operation enabled; recover: drive 3 from its fault, with
    the fault reset edge (0x0000 then 0x0080)."""
    e = Enabler(STEP_TIMEOUT)
    sent, states = [], []
    for rx, tx in cycles(phase):
        d = drive(rx, pos)
        states.append(decode_state(d.statusword))
        sent.append(cw(tx, pos))
        assert e.step(d.statusword, d.mode_display) == cw(tx, pos)
    assert states[-1] == State.OPERATION_ENABLED and e.done
    if pos == 3:
        assert states[0] == State.FAULT and drive(cycles(phase)[0][0], 3).error_code == 0x2310
        first_reset = sent.index(0x0080)
        assert sent[first_reset - 1] == 0x0000  # bit 7 low for a cycle, then the rising edge
    else:
        assert states[0] == State.SWITCH_ON_DISABLED
        assert sent[:6] == [0x0006, 0x0006, 0x0007, 0x0007, 0x000F, 0x000F]


def test_quick_stop_goes_out_in_the_cycle_the_fault_shows():
    for rx, tx in cycles("drive_fault"):
        faulted = decode_state(drive(rx, 3).statusword) in (
            State.FAULT_REACTION_ACTIVE,
            State.FAULT,
        )
        assert (cw(tx, 1), cw(tx, 3)) == ((0x0002, 0x0002) if faulted else (0x000F, 0x000F))
    assert any(
        decode_state(drive(rx, 1).statusword) == State.QUICK_STOP_ACTIVE
        for rx, _ in cycles("drive_fault")
    )


def test_bias_pulse_replays():
    b = BiasCommand()
    b.request()
    sent, busy_seen = [], False
    for rx, tx in cycles("bias"):
        status = unpack_axia_inputs(bytes.fromhex(rx["7"])).status
        busy_seen |= bool(status & 8)
        control1 = int.from_bytes(bytes.fromhex(tx["7"])[:4], "little")
        sent.append(control1)
        assert b.control1(status) == control1
    assert sent[:3] == [1, 1, 0]  # bit 0 for two cycles, then cleared
    assert busy_seen and not b.busy


def test_stalled_counter_replays_to_the_recorded_trip():
    s = StaleDetector(DATA["sensor_stale_cycles"])
    pairs = cycles("stall")
    s.update(unpack_axia_inputs(bytes.fromhex(pairs[0][0]["7"])).sample_counter)
    for rx, tx in pairs[1:]:
        a = unpack_axia_inputs(bytes.fromhex(rx["7"]))
        s.update(a.sample_counter)
        assert not status_is_error(a.status)
        assert (cw(tx, 1) == 0x0002) == s.stale


def test_recorded_wrench_decodes_with_the_sensors_counts_per_unit():
    cal = Calibration(DATA["counts_per_force"], DATA["counts_per_torque"])
    rx = cycles("hold")[0][0]
    out = np.empty(6)
    cal.wrench(unpack_axia_inputs(bytes.fromhex(rx["7"])).counts, out)
    assert 5.0 < np.linalg.norm(out[:3]) < 50.0  # the tool's weight (N), not counts
    assert np.linalg.norm(out[3:]) < 5.0
