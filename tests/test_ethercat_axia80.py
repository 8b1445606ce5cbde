"""Axia80 codecs: wrench scaling from the sensor's own cpf/cpt, status decode, stale detection,
and the bias pulse on Control 1."""

import numpy as np
import pytest

from backends.ethercat import axia80
from backends.ethercat.axia80 import BiasCommand, BiasPhase, Calibration, StaleDetector
from backends.ethercat.pdo import AXIA_OUT, unpack_axia_inputs


def test_wrench_uses_the_reported_counts_per_unit():
    raw = bytes.fromhex("40420f00c0bdf0ff00000000e803000018fcffff010000000000000007000000")
    counts = unpack_axia_inputs(raw).counts
    out = np.empty(6)
    Calibration(1_000_000, 1_000_000).wrench(counts, out)
    assert out == pytest.approx([1.0, -1.0, 0.0, 1e-3, -1e-3, 1e-6])
    Calibration(500_000, 2_000).wrench(counts, out)
    assert out == pytest.approx([2.0, -2.0, 0.0, 0.5, -0.5, 5e-4])


def test_calibration_refuses_non_positive():
    with pytest.raises(ValueError, match=r"0x2021:37/38.*> 0"):
        Calibration(0, 1000)


@pytest.mark.parametrize(
    ("status", "error", "text"),
    [
        (0x00000000, False, "0x00000000 (ok)"),
        (0x00000008, False, "0x00000008 (busy)"),
        (0x04000000, False, "0x04000000 (gage out-of-range warning)"),
        (0x80000004, True, "0x80000004 (any error, broken gage)"),
        (0x40000000, True, "0x40000000 (sensing range exceeded)"),
        (0x90000000, True, "0x90000000 (any error, simulated error)"),
        (0x00000021, True, "0x00000021 (hardware/stack error, internal temperature out of range)"),
        (0x00000010, False, "0x00000010 (bit 4)"),
    ],
)
def test_status_decode(status, error, text):
    assert axia80.status_is_error(status) is error
    assert axia80.describe_status(status) == text


def test_stale_after_n_unchanged_samples():
    s = StaleDetector(3)
    for c in (1, 2, 3):
        s.update(c)
    assert not s.stale
    assert [s.update(3) for _ in range(3)] == [1, 2, 3]
    assert s.stale
    s.update(4)
    assert not s.stale and s.unchanged == 0


def test_bias_pulse_bytes():
    """Control 1 per cycle as sent, against the status each cycle received (bit 3 = busy)."""
    b = BiasCommand(pulse_cycles=2, min_settle_cycles=2)
    b.request()
    statuses = [0, 0, 8, 8, 8, 0, 0]
    sent = [AXIA_OUT.pack(b.control1(s), 0)[:4] for s in statuses]
    assert sent[:2] == [b"\x01\x00\x00\x00"] * 2  # bit 0 set for 2 cycles
    assert sent[2:] == [b"\x00\x00\x00\x00"] * 5  # then cleared
    assert b.phase == BiasPhase.IDLE and b.done_count == 1


def test_bias_waits_for_busy_to_clear_and_times_out():
    b = BiasCommand(pulse_cycles=2, min_settle_cycles=1, timeout_cycles=5)
    b.request()
    for _ in range(2):
        b.control1(0)
    for _ in range(4):
        b.control1(8)
        assert b.busy
    for _ in range(3):
        b.control1(8)
    assert b.phase == BiasPhase.FAILED and not b.busy


def test_bias_pulse_needs_two_cycles():
    with pytest.raises(ValueError, match=">= 2 cycles"):
        BiasCommand(pulse_cycles=1)
