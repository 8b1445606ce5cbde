"""The emulated ATI Axia80 (backends/vbus/axia80.py): counts from the wrench with the advertised
counts per unit, bias (tare) with the busy bit, status bits, the sample counter. No network."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from backends.vbus.axia80 import BIAS_SAMPLES, Axia80
from backends.vbus.od import OP, SAFE_OP

IN = struct.Struct("<6iII")  # TxPDO 0x1A00
OUT = struct.Struct("<II")  # RxPDO 0x1601


def sensor(cpf=1_000_000, cpt=1_000_000) -> Axia80:
    s = Axia80(counts_per_force=cpf, counts_per_torque=cpt)
    s.set_al_state(OP)
    return s


def cycle(s: Axia80, wrench, ctrl1=0, ctrl2=0, fresh=True):
    s.apply_outputs(OUT.pack(ctrl1, ctrl2))
    s.sample(np.asarray(wrench, dtype=float), fresh)
    buf = bytearray(IN.size)
    s.pack_inputs(buf)
    return IN.unpack(buf)


W = [12.5, -3.25, 40.0, 0.125, -0.5, 0.0625]


@pytest.mark.parametrize("cpf, cpt", [(1_000_000, 1_000_000), (250_000, 4_000_000)])
def test_counts_decode_with_the_advertised_calibration(cpf, cpt):
    s = sensor(cpf, cpt)
    *counts, status, counter = cycle(s, W)
    got_cpf = struct.unpack("<i", s.od.upload(0x2021, 0x37))[0]
    got_cpt = struct.unpack("<i", s.od.upload(0x2021, 0x38))[0]
    decoded = [c / got_cpf for c in counts[:3]] + [c / got_cpt for c in counts[3:]]
    np.testing.assert_allclose(decoded, W, atol=1 / min(cpf, cpt))
    assert counts[0] == round(12.5 * cpf) and counts[3] == round(0.125 * cpt)
    assert status == 0 and counter == 1


def test_sample_counter_and_stall():
    s = sensor()
    counters = [cycle(s, W)[7] for _ in range(5)]
    assert counters == [1, 2, 3, 4, 5]
    assert cycle(s, W, fresh=False)[7] == 5  # no new sample: no new count
    s.stalled = True
    frozen = [cycle(s, [v + 1 for v in W])[:8] for _ in range(3)]
    assert all(f == frozen[0] for f in frozen) and frozen[0][7] == 6 - 1
    s.stalled = False
    assert cycle(s, W)[7] == 6


def test_bias_tares_over_a_few_samples_with_busy():
    s = sensor()
    cycle(s, W)
    statuses = []
    for k in range(BIAS_SAMPLES + 2):
        *counts, status, _ = cycle(s, W, ctrl1=1 if k < 2 else 0)  # pulse bit 0 for 2 cycles
        statuses.append(status)
    assert [bool(st & 0x8) for st in statuses] == [True] * (BIAS_SAMPLES - 1) + [False] * 3
    assert counts[:6] == [0] * 6  # same load as at bias time -> zero
    *counts, status, _ = cycle(s, [v + 1.0 for v in W])
    assert counts[:3] == [1_000_000] * 3 and status == 0
    # holding bit 0 high biases once (its rising edge); bit 2 clears the bias
    busy = [bool(cycle(s, W, ctrl1=1)[6] & 0x8) for _ in range(BIAS_SAMPLES + 3)]
    assert busy == [True] * (BIAS_SAMPLES - 1) + [False] * 4
    assert cycle(s, W, ctrl1=4)[0] == round(W[0] * 1e6)


def test_simulated_error_is_mirrored_in_status():
    s = sensor()
    assert cycle(s, W, ctrl2=1 << 31)[6] == (1 << 28) | (1 << 31)
    assert cycle(s, W)[6] == 0


def test_injected_status_bits():
    s = sensor()
    s.inject_status(1 << 30)  # range exceeded: an error, so "any error" too
    assert cycle(s, W)[6] == (1 << 30) | (1 << 31)
    s.inject_status(1 << 26)  # gage warning: not an error
    assert cycle(s, W)[6] == 1 << 26
    s.inject_status(0)
    assert cycle(s, W)[6] == 0


def test_real_overload_sets_range_exceeded():
    status = cycle(sensor(), [0, 0, 1000.0, 0, 0, 0])[6]
    assert status & (1 << 30) and status & (1 << 31)


def test_outputs_ignored_outside_op():
    s = sensor()
    s.set_al_state(SAFE_OP)
    assert cycle(s, W, ctrl2=1 << 31)[6] == 0
