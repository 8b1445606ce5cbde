"""PDO byte layouts (ECAT_CONTRACT) and the joint scaling counts <-> rad."""

import math

import numpy as np
import pytest

from backends.ethercat import pdo
from backends.ethercat.config import load_ethercat_config
from backends.ethercat.pdo import ArmScale, JointScale


def test_sizes_match_the_mapping_entries():
    assert pdo.DRIVE_OUT.size == pdo.entries_bits(pdo.DRIVE_RX_ENTRIES) // 8 == 14
    assert pdo.DRIVE_IN.size == pdo.entries_bits(pdo.DRIVE_TX_ENTRIES) // 8 == 20
    assert pdo.AXIA_OUT.size == pdo.entries_bits(pdo.AXIA_RX_ENTRIES) // 8 == 8
    assert pdo.AXIA_IN.size == pdo.entries_bits(pdo.AXIA_TX_ENTRIES) // 8 == 32


def test_drive_outputs_bytes():
    buf = bytearray(14 * 2)
    pdo.pack_drive_outputs(buf, 14, 0x000F, -123456, 1000, -5)
    assert bytes(buf[:14]) == bytes(14)
    assert bytes(buf[14:]) == bytes.fromhex("0f00c01dfeffe8030000fbff0800")


def test_drive_inputs_bytes():
    raw = bytes.fromhex("371640e201009cffffff0a0008001023f6ffffff")
    d = pdo.unpack_drive_inputs(raw)
    assert d == pdo.DriveInputs(0x1637, 123456, -100, 10, 8, 0x2310, -10)


def test_axia_bytes():
    raw = bytes.fromhex("40420f00c0bdf0ff00000000e803000018fcffff01000000040000802a000000")
    a = pdo.unpack_axia_inputs(raw, 0)
    assert a.counts == (1_000_000, -1_000_000, 0, 1000, -1000, 1)
    assert a.status == 0x80000004 and a.sample_counter == 42
    out = bytearray(8)
    pdo.pack_axia_outputs(out, 0, 1, 1 << 31)
    assert bytes(out) == bytes.fromhex("0100000000000080")


def test_mapping_writes_order_and_sizes():
    w = pdo.mapping_writes(0x1601, pdo.AXIA_RX_ENTRIES, 0x1C12)
    assert w == [
        (0x1C12, 0, b"\x00"),
        (0x1601, 0, b"\x00"),
        (0x1601, 1, bytes.fromhex("20011070")),
        (0x1601, 2, bytes.fromhex("20021070")),
        (0x1601, 0, b"\x02"),
        (0x1C12, 1, bytes.fromhex("0116")),
        (0x1C12, 0, b"\x01"),
    ]


def test_scaling_formula():
    s = JointScale(2**20, 101.0, -1, 0.1)
    counts = 2**20 * 101 // 4  # a quarter joint turn
    assert s.to_rad(counts) == pytest.approx(-math.pi / 2 + 0.1)
    assert s.to_counts(-math.pi / 2 + 0.1) == counts
    assert s.vel_to_rad_s(counts) == pytest.approx(-math.pi / 2)


@pytest.mark.parametrize("joint", load_ethercat_config().joints, ids=lambda j: j.name)
def test_scaling_round_trip_with_the_configured_signs_and_offsets(joint):
    s = JointScale.of(joint)
    for q in (-2.5, -0.3, 0.0, 1e-6, 0.7, 3.0):
        c = s.to_counts(q)
        assert abs(s.to_rad(c) - q) <= 0.5 / s.counts_per_rad + 1e-15
        assert s.to_counts(s.to_rad(c)) == c
        assert s.vel_to_rad_s(s.vel_to_counts_s(q)) == pytest.approx(q, abs=1e-6)


def test_default_config_mixes_signs_and_offsets():
    joints = load_ethercat_config().joints
    assert {j.sign for j in joints} == {1, -1}
    assert len({j.offset_rad for j in joints}) > 2


def test_arm_scale_matches_joint_scale():
    joints = [JointScale.of(j) for j in load_ethercat_config().joints]
    arm = ArmScale(joints)
    q = np.array([0.3, -1.2, 0.5, 2.0, -0.4, 1.0])
    counts = arm.to_counts(q)
    out = np.empty(6)
    arm.to_rad(np.array(counts, dtype=float), out)
    assert out == pytest.approx([j.to_rad(c) for j, c in zip(joints, counts, strict=True)])
    assert out == pytest.approx(q, abs=1e-6)


def test_counts_outside_i32_refused():
    s = JointScale(2**20, 101.0)
    with pytest.raises(ValueError, match="outside the I32 range of 0x607A"):
        s.to_counts(200.0)
