"""EtherCAT frames and datagrams: parsing, the working-counter rules, and building test frames.

Layout (vbus-emulator.md section 1; ESC-I Table 3): Ethernet header (14 B, EtherType 0x88A4),
EtherCAT header u16 (bits 0-10 = bytes that follow, bits 12-15 = type 1), then datagrams:
cmd u8, idx u8, ADP u16, ADO u16, len u16 (bits 0-10 n, bit 15 more follow), IRQ u16, n data
bytes, WKC u16. Logical commands address ADP | ADO << 16. A slave answers IN PLACE: same
length, layout and cmd bytes; only data, WKC and (auto-increment/broadcast) ADP change.

WKC (ESC-I Table 5): +1 per slave for a successful read, +1 for a successful write, +2 for
the write part of a read-write command (so +3 for both).
"""

from __future__ import annotations

import enum
import struct
from typing import NamedTuple

ETHERTYPE = 0x88A4
ETH_HEADER = 14
ECAT_HEADER = 2
DATAGRAM_HEADER = 10
WKC_SIZE = 2
MAX_DATAGRAM_DATA = 0x7FF
MORE_FOLLOWS = 0x8000
ECAT_TYPE_DLPDU = 1

HEADER = struct.Struct("<BBHHHH")  # cmd, idx, adp, ado, len, irq
U16 = struct.Struct("<H")


class Cmd(enum.IntEnum):
    NOP = 0
    APRD = 1
    APWR = 2
    APRW = 3
    FPRD = 4
    FPWR = 5
    FPRW = 6
    BRD = 7
    BWR = 8
    BRW = 9
    LRD = 10
    LWR = 11
    LRW = 12
    ARMW = 13
    FRMW = 14


AUTO_INCREMENT = frozenset({Cmd.APRD, Cmd.APWR, Cmd.APRW, Cmd.ARMW})
CONFIGURED = frozenset({Cmd.FPRD, Cmd.FPWR, Cmd.FPRW, Cmd.FRMW})
BROADCAST = frozenset({Cmd.BRD, Cmd.BWR, Cmd.BRW})
LOGICAL = frozenset({Cmd.LRD, Cmd.LWR, Cmd.LRW})
READS = frozenset({Cmd.APRD, Cmd.FPRD, Cmd.BRD, Cmd.LRD, Cmd.APRW, Cmd.FPRW, Cmd.BRW, Cmd.LRW})
WRITES = frozenset({Cmd.APWR, Cmd.FPWR, Cmd.BWR, Cmd.LWR, Cmd.APRW, Cmd.FPRW, Cmd.BRW, Cmd.LRW})
READ_WRITE = frozenset({Cmd.APRW, Cmd.FPRW, Cmd.BRW, Cmd.LRW})


def wkc_increment(cmd: int, read_ok: bool, write_ok: bool) -> int:
    """What one slave adds to the WKC of `cmd` (ESC-I Table 5): read +1, write +1, and +2 for
    the write part of a read-write command."""
    inc = 1 if read_ok and cmd in READS else 0
    if write_ok and cmd in WRITES:
        inc += 2 if cmd in READ_WRITE else 1
    return inc


class FrameError(ValueError):
    """A frame that is not a well-formed EtherCAT frame (it is dropped, not answered)."""


class Datagram(NamedTuple):
    """One datagram of a frame; offsets are into the whole Ethernet frame. (A NamedTuple:
    built for every datagram of every frame, so it must be cheap.)"""

    offset: int  # of the datagram header
    cmd: int
    idx: int
    adp: int
    ado: int
    length: int  # n, data bytes

    @property
    def data_offset(self) -> int:
        return self.offset + DATAGRAM_HEADER

    @property
    def wkc_offset(self) -> int:
        return self.offset + DATAGRAM_HEADER + self.length

    @property
    def logical_address(self) -> int:
        return self.adp | self.ado << 16


def parse(frame: bytes | bytearray | memoryview, nbytes: int | None = None) -> list[Datagram]:
    """The datagrams of an EtherCAT frame of `nbytes` bytes; raises FrameError."""
    nbytes = len(frame) if nbytes is None else nbytes
    if nbytes < ETH_HEADER + ECAT_HEADER + DATAGRAM_HEADER + WKC_SIZE:
        raise FrameError(f"frame of {nbytes} bytes is too short for one datagram")
    if frame[12] << 8 | frame[13] != ETHERTYPE:
        raise FrameError(f"EtherType 0x{frame[12] << 8 | frame[13]:04X}, expected 0x88A4")
    (head,) = U16.unpack_from(frame, ETH_HEADER)
    if head >> 12 != ECAT_TYPE_DLPDU:
        raise FrameError(f"EtherCAT header type {head >> 12}, only 1 (DLPDU) is served")
    end = ETH_HEADER + ECAT_HEADER + (head & 0x7FF)
    if end > nbytes:
        raise FrameError(f"EtherCAT length {head & 0x7FF} runs past the {nbytes}-byte frame")
    out: list[Datagram] = []
    off = ETH_HEADER + ECAT_HEADER
    while True:
        if off + DATAGRAM_HEADER + WKC_SIZE > end:
            raise FrameError(f"datagram header at byte {off} runs past the EtherCAT payload")
        cmd, idx, adp, ado, ln, _irq = HEADER.unpack_from(frame, off)
        n = ln & MAX_DATAGRAM_DATA
        if off + DATAGRAM_HEADER + n + WKC_SIZE > end:
            raise FrameError(f"datagram at byte {off} ({n} data bytes) runs past the payload")
        out.append(Datagram(off, cmd, idx, adp, ado, n))
        off += DATAGRAM_HEADER + n + WKC_SIZE
        if not ln & MORE_FOLLOWS:
            return out


def build(
    datagrams: list[tuple[int, int, int, bytes | int]],
    *,
    idx: int = 1,
    src: bytes = b"\x01\x01\x01\x01\x01\x01",
) -> bytearray:
    """A frame as SOEM sends it (for tests and benchmarks): (cmd, adp, ado, data or the number
    of zero bytes a read sends) per datagram, WKC 0."""
    body = bytearray()
    for k, (cmd, adp, ado, data) in enumerate(datagrams):
        payload = bytes(data)  # an int n gives n zero bytes
        more = MORE_FOLLOWS if k < len(datagrams) - 1 else 0
        body += HEADER.pack(cmd, idx, adp & 0xFFFF, ado & 0xFFFF, len(payload) | more, 0)
        body += payload + b"\0\0"
    head = U16.pack(ECAT_TYPE_DLPDU << 12 | len(body))
    return bytearray(b"\xff" * 6 + src + ETHERTYPE.to_bytes(2, "big") + head + body)


def data_of(frame: bytes | bytearray, dg: Datagram) -> bytes:
    return bytes(frame[dg.data_offset : dg.wkc_offset])


def wkc_of(frame: bytes | bytearray, dg: Datagram) -> int:
    return U16.unpack_from(frame, dg.wkc_offset)[0]


def adp_of(frame: bytes | bytearray, dg: Datagram) -> int:
    return U16.unpack_from(frame, dg.offset + 2)[0]
