"""The CoE SDO server of one slave: upload/download expedited, normal and segmented, complete
access, aborts, emergencies (vbus-emulator.md section 6; ETG.1000.6 section 5.6.2); SDO
information requests go to sdo_info.py.

Offsets below are into the CoE payload (the mailbox message without its 6-byte header):
0 CoE header u16 (bits 12-15 service: 1 emergency, 2 SDO request, 3 SDO response, 8 info),
2 command, 3 index u16, 5 subindex, 6 data / size u32, 10 data of a normal transfer; a
segment carries its data from offset 3. Aborts go out with service 2, as SOES does: SOEM
takes an abort with service 3 for a normal response (a silently "successful" write).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from . import sdo_info
from .od import ObjectDictionary, SdoAbort

SERVICE_EMERGENCY = 1
SERVICE_SDO_REQUEST = 2
SERVICE_SDO_RESPONSE = 3
SERVICE_SDO_INFO = 8

ABORT_TOGGLE = 0x05030000
ABORT_UNKNOWN_COMMAND = 0x05040001
ABORT_LENGTH = 0x06070010

SDO = struct.Struct("<HBHB")  # CoE header, command, index, subindex
SDO_FULL = struct.Struct("<HBHBI")  # ... and the u32 at 6 (data or size)
SEGMENT_MIN = 7  # a segment frame carries at least 7 data bytes (padded)
_HDR_RESPONSE = SERVICE_SDO_RESPONSE << 12
_HDR_REQUEST = SERVICE_SDO_REQUEST << 12


@dataclass
class _Transfer:
    """A segmented transfer in progress."""

    index: int
    sub: int
    complete: bool
    data: bytearray
    size: int  # total bytes (download: announced; upload: len(data))
    pos: int = 0  # upload: bytes sent so far
    toggle: int = 0  # the toggle bit the next segment request must carry


def abort(index: int, sub: int, code: int) -> bytes:
    return SDO_FULL.pack(_HDR_REQUEST, 0x80, index, sub, code)


def emergency(code: int, register: int, data: bytes = b"") -> bytes:
    """A CoE emergency payload: {u16 error code, u8 error register, 5 bytes}."""
    if len(data) > 5:
        raise ValueError(f"emergency data is at most 5 bytes, got {len(data)}")
    return struct.pack("<HHB", SERVICE_EMERGENCY << 12, code, register) + data.ljust(5, b"\0")


class CoeServer:
    """Serves SDO requests from `od`. `size_in`/`size_out`: SM0/SM1 lengths [B]."""

    def __init__(self, od: ObjectDictionary, size_in: int = 128, size_out: int = 128):
        self.od = od
        self.size_in = size_in
        self.size_out = size_out
        self._upload: _Transfer | None = None
        self._download: _Transfer | None = None

    def reset(self) -> None:
        self._upload = self._download = None

    def handle(self, payload: bytes) -> list[bytes]:
        """One CoE request -> the CoE replies (mailbox handler)."""
        if len(payload) < 2:
            return []
        service = payload[1] >> 4
        if service == SERVICE_SDO_REQUEST and len(payload) >= SDO.size:
            return self._sdo(payload)
        if service == SERVICE_SDO_INFO:
            return sdo_info.handle(self.od, payload, self.size_out)
        return []

    def _sdo(self, p: bytes) -> list[bytes]:
        _, cmd, index, sub = SDO.unpack_from(p)
        ccs = cmd >> 5
        if ccs in (0, 3):  # segments carry data where the index was: abort with the transfer's
            t = self._download if ccs == 0 else self._upload
            index, sub = (t.index, t.sub) if t is not None else (0, 0)
        try:
            if ccs == 1:
                return [self._download_initiate(p, cmd, index, sub)]
            if ccs == 0:
                return [self._download_segment(p, cmd)]
            if ccs == 2:
                return [self._upload_initiate(cmd, index, sub)]
            if ccs == 3:
                return [self._upload_segment(cmd)]
            if ccs == 4:  # the master aborts the transfer: no reply
                self.reset()
                return []
            raise SdoAbort(ABORT_UNKNOWN_COMMAND, f"SDO command 0x{cmd:02X}")
        except SdoAbort as e:
            self.reset()
            return [abort(index, sub, e.code)]

    # ---- upload -------------------------------------------------------------------------
    def _upload_initiate(self, cmd: int, index: int, sub: int) -> bytes:
        complete = bool(cmd & 0x10)
        data = self.od.upload(index, sub, complete)
        n = len(data)
        if 0 < n <= 4:
            return SDO.pack(_HDR_RESPONSE, 0x43 | (4 - n) << 2, index, sub) + data.ljust(4, b"\0")
        room = self.size_out - 16  # 6 mailbox + 10 SDO header and size
        head = SDO_FULL.pack(_HDR_RESPONSE, 0x41, index, sub, n)
        if n <= room:
            self._upload = None
            return head + data
        self._upload = _Transfer(index, sub, complete, bytearray(data), n, pos=room)
        return head + data[:room]

    def _upload_segment(self, cmd: int) -> bytes:
        t, toggle = _next_segment(
            self._upload, cmd, "upload", "upload segment without an upload in progress"
        )
        room = self.size_out - 9  # 6 mailbox + 2 CoE + 1 command
        chunk = bytes(t.data[t.pos : t.pos + room])
        t.pos += len(chunk)
        last = t.pos >= t.size
        unused = SEGMENT_MIN - len(chunk) if len(chunk) < SEGMENT_MIN else 0
        if last:
            self._upload = None
        seg_cmd = toggle | unused << 1 | (1 if last else 0)
        return struct.pack("<HB", _HDR_RESPONSE, seg_cmd) + chunk.ljust(SEGMENT_MIN, b"\0")

    # ---- download -----------------------------------------------------------------------
    def _download_initiate(self, p: bytes, cmd: int, index: int, sub: int) -> bytes:
        complete = bool(cmd & 0x10)
        if cmd & 0x02:  # expedited: data at 6, 4 - n bytes if the size is indicated
            n = 4 - (cmd >> 2 & 0x03) if cmd & 0x01 else 4
            self.od.download(index, sub, bytes(p[6 : 6 + n]), complete)
            return self._download_ok(index, sub)
        if len(p) < SDO_FULL.size:
            raise SdoAbort(ABORT_UNKNOWN_COMMAND, "normal download without a size")
        size = SDO_FULL.unpack_from(p)[4]
        first = bytes(p[10 : 10 + size])
        if len(first) >= size:
            self.od.download(index, sub, first, complete)
            self._download = None
        else:
            self._download = _Transfer(index, sub, complete, bytearray(first), size)
        return self._download_ok(index, sub)

    def _download_segment(self, p: bytes, cmd: int) -> bytes:
        t, toggle = _next_segment(
            self._download, cmd, "download", "download segment without a download"
        )
        last = bool(cmd & 0x01)
        body = p[3:]
        n = len(body)
        if last and n == SEGMENT_MIN:
            n -= cmd >> 1 & 0x07
        t.data += body[:n]
        reply = struct.pack("<HB", _HDR_RESPONSE, 0x20 | toggle) + bytes(SEGMENT_MIN)
        if last:
            self._download = None
            if len(t.data) != t.size:
                raise SdoAbort(ABORT_LENGTH, f"{len(t.data)} bytes sent, {t.size} announced")
            self.od.download(t.index, t.sub, bytes(t.data), t.complete)
        return reply

    @staticmethod
    def _download_ok(index: int, sub: int) -> bytes:
        return SDO_FULL.pack(_HDR_RESPONSE, 0x60, index, sub, 0)


def _next_segment(t: _Transfer | None, cmd: int, what: str, missing: str) -> tuple[_Transfer, int]:
    """The transfer a segment of `what` (upload/download) continues and its toggle bit (0x10),
    which must alternate; flips the expected toggle. Aborts with `missing` if none is open."""
    if t is None:
        raise SdoAbort(ABORT_UNKNOWN_COMMAND, missing)
    toggle = cmd & 0x10
    if toggle != t.toggle:
        raise SdoAbort(ABORT_TOGGLE, f"{what} segment toggle bit not alternated")
    t.toggle ^= 0x10
    return t, toggle
