"""Process-data layouts of the bus (ECAT_CONTRACT: the PDO mapping the master writes in
PRE-OP) as preallocated `struct.Struct`s, and the joint unit scaling counts <-> rad.

Pure: no pysoem here. The byte layouts are little-endian, as on the wire.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

CSP = 8  # 0x6060 modes of operation: cyclic synchronous position

# mapping entries: index << 16 | subindex << 8 | bit length (0x0000_0008 = 8 bits of padding)
DRIVE_RXPDO = 0x1600
DRIVE_RX_ENTRIES = (0x60400010, 0x607A0020, 0x60FF0020, 0x60710010, 0x60600008, 0x00000008)
DRIVE_TXPDO = 0x1A00
DRIVE_TX_ENTRIES = (
    *(0x60410010, 0x60640020, 0x606C0020, 0x60770010, 0x60610008, 0x00000008),
    *(0x603F0010, 0x60F40020),
)
AXIA_RXPDO = 0x1601
AXIA_RX_ENTRIES = (0x70100120, 0x70100220)
AXIA_TXPDO = 0x1A00
AXIA_TX_ENTRIES = (*(0x60000120 + (k << 8) for k in range(6)), 0x60100020, 0x60200020)

# controlword, target position, target velocity, target torque, modes of operation, pad
DRIVE_OUT = struct.Struct("<HiihbB")
# statusword, position, velocity, torque, modes display, pad, error code, following error
DRIVE_IN = struct.Struct("<HiihbBHi")
AXIA_OUT = struct.Struct("<II")  # Control 1, Control 2
AXIA_IN = struct.Struct("<6iII")  # Fx Fy Fz Tx Ty Tz counts, status, sample counter

I32_MIN, I32_MAX = -(2**31), 2**31 - 1


def entries_bits(entries: tuple[int, ...]) -> int:
    return sum(e & 0xFF for e in entries)


def mapping_writes(pdo: int, entries: tuple[int, ...], assign: int) -> list[tuple[int, int, bytes]]:
    """The SDO downloads (index, subindex, data) that map `entries` into PDO `pdo` and assign
    it to the sync manager object `assign` (0x1C12 outputs, 0x1C13 inputs), in the order a
    flexible-mapping slave accepts: unassign, clear, entries, count, assign, count."""
    u8, u16, u32 = struct.Struct("<B"), struct.Struct("<H"), struct.Struct("<I")
    out = [(assign, 0, u8.pack(0)), (pdo, 0, u8.pack(0))]
    out += [(pdo, i + 1, u32.pack(e)) for i, e in enumerate(entries)]
    out += [(pdo, 0, u8.pack(len(entries))), (assign, 1, u16.pack(pdo)), (assign, 0, u8.pack(1))]
    return out


class DriveInputs(NamedTuple):
    statusword: int
    position: int  # 0x6064 [counts]
    velocity: int  # 0x606C [counts/s]
    torque: int  # 0x6077 [per mille of rated torque]
    mode_display: int  # 0x6061
    error_code: int  # 0x603F
    following_error: int  # 0x60F4 [counts]


def unpack_drive_inputs(buf, offset: int = 0) -> DriveInputs:
    sw, pos, vel, tq, mode, _pad, err, ferr = DRIVE_IN.unpack_from(buf, offset)
    return DriveInputs(sw, pos, vel, tq, mode, err, ferr)


def pack_drive_outputs(
    buf: bytearray,
    offset: int,
    controlword: int,
    target_position: int,
    target_velocity: int = 0,
    target_torque: int = 0,
    mode: int = CSP,
) -> None:
    DRIVE_OUT.pack_into(
        buf, offset, controlword, target_position, target_velocity, target_torque, mode, 0
    )


class AxiaInputs(NamedTuple):
    counts: tuple[int, int, int, int, int, int]  # Fx Fy Fz Tx Ty Tz
    status: int  # 0x6010
    sample_counter: int  # 0x6020


def unpack_axia_inputs(buf, offset: int = 0) -> AxiaInputs:
    v = AXIA_IN.unpack_from(buf, offset)
    return AxiaInputs(v[:6], v[6], v[7])


def pack_axia_outputs(buf: bytearray, offset: int, control1: int, control2: int = 0) -> None:
    AXIA_OUT.pack_into(buf, offset, control1, control2)


@dataclass(frozen=True)
class JointScale:
    """q [rad] = sign * 2 pi * counts / (counts_per_rev * gear_ratio) + offset_rad, velocities
    with the same factor and no offset."""

    counts_per_rev: int
    gear_ratio: float
    sign: int = 1
    offset_rad: float = 0.0

    @classmethod
    def of(cls, joint) -> JointScale:
        """From a config.JointSlave (or anything with the same four fields)."""
        return cls(joint.counts_per_rev, joint.gear_ratio, joint.sign, joint.offset_rad)

    @property
    def counts_per_rad(self) -> float:
        """Motor encoder counts per radian of the joint."""
        return self.counts_per_rev * self.gear_ratio / (2 * math.pi)

    def to_rad(self, counts: int) -> float:
        return self.sign * counts / self.counts_per_rad + self.offset_rad

    def to_counts(self, q_rad: float) -> int:
        c = round((q_rad - self.offset_rad) * self.sign * self.counts_per_rad)
        if not I32_MIN <= c <= I32_MAX:
            raise ValueError(
                f"{q_rad} rad is {c} counts, outside the I32 range of 0x607A "
                f"(+-{I32_MAX / self.counts_per_rad:.1f} rad from offset {self.offset_rad})"
            )
        return c

    def vel_to_rad_s(self, counts_s: int) -> float:
        return self.sign * counts_s / self.counts_per_rad

    def vel_to_counts_s(self, dq_rad_s: float) -> int:
        return round(dq_rad_s * self.sign * self.counts_per_rad)


class ArmScale:
    """The JointScale of every joint as arrays, for the per-cycle conversions."""

    def __init__(self, joints: list[JointScale]):
        self.joints = joints
        self.sign = np.array([j.sign for j in joints], dtype=float)
        self.offset = np.array([j.offset_rad for j in joints], dtype=float)
        self.per_rad = np.array([j.counts_per_rad for j in joints], dtype=float)
        self._rad_per_count = self.sign / self.per_rad

    def to_rad(self, counts: np.ndarray, out: np.ndarray) -> np.ndarray:
        np.multiply(counts, self._rad_per_count, out=out)
        out += self.offset
        return out

    def vel_to_rad_s(self, counts_s: np.ndarray, out: np.ndarray) -> np.ndarray:
        return np.multiply(counts_s, self._rad_per_count, out=out)

    def to_counts(self, q_rad: np.ndarray) -> list[int]:
        return [j.to_counts(q) for j, q in zip(self.joints, q_rad.tolist(), strict=True)]
