"""Mailbox handshake and the CoE SDO server without a network, driven the way SOEM's
ecx_mbxsend/ecx_mbxreceive/ecx_SDOread/ecx_SDOwrite drive them (vbus-emulator.md section 6)."""

from __future__ import annotations

import struct

import pytest
from vbus_master import BLOB, STATION0, Master, ring

from backends.vbus.od import Access, DataType, var

S1 = STATION0
MBX = 128
SM0, SM1 = 0x1000, 0x1080


class Client:
    """SOEM's mailbox and SDO client against one slave."""

    def __init__(self, m: Master, station: int = S1):
        self.m = m
        self.station = station
        self.cnt = 0

    def _next(self) -> int:
        self.cnt = self.cnt % 7 + 1
        return self.cnt

    def send(self, payload: bytes, mtype: int = 3, cnt: int | None = None) -> int:
        status, wkc = self.m.fprd(self.station, 0x0805, 1)
        assert wkc == 1 and not status[0] & 0x08, "write mailbox not empty"
        cnt = self._next() if cnt is None else cnt
        msg = struct.pack("<HHBB", len(payload), 0, 0, mtype | cnt << 4) + payload
        return self.m.fpwr(self.station, SM0, msg.ljust(MBX, b"\0"))

    def full(self) -> bool:
        status, _ = self.m.fprd(self.station, 0x080D, 2)
        return bool(status[0] & 0x08)

    def receive(self) -> tuple[int, bytes] | None:
        """(mailbox type, payload) or None if SM1 is empty."""
        if not self.full():
            return None
        data, wkc = self.m.fprd(self.station, SM1, MBX)
        assert wkc == 1
        length, _a, _p, t = struct.unpack_from("<HHBB", data)
        return t & 0x0F, data[6 : 6 + length]

    def request(self, payload: bytes) -> bytes:
        assert self.send(payload) == 1
        got = self.receive()
        assert got is not None and got[0] == 3
        return got[1]

    # SDO requests, as SOEM builds them
    def upload(self, index: int, sub: int, ca: bool = False) -> bytes:
        r = self.request(struct.pack("<HBHBI", 0x2000, 0x50 if ca else 0x40, index, sub, 0))
        _hdr, cmd, r_index = struct.unpack_from("<HBH", r)
        _check(r)
        assert r_index == index
        if cmd & 0x02:
            return r[6 : 6 + 4 - (cmd >> 2 & 3)]
        size = struct.unpack_from("<I", r, 6)[0]
        data = bytearray(r[10:])
        toggle = 0
        while len(data) < size:
            seg = self.request(struct.pack("<HBHBI", 0x2000, 0x60 | toggle, index, sub, 0))
            _check(seg)
            assert seg[2] & 0xE0 == 0 and seg[2] & 0x10 == toggle
            n = len(seg) - 3
            if seg[2] & 1 and n == 7:
                n -= seg[2] >> 1 & 7
            data += seg[3 : 3 + n]
            toggle ^= 0x10
            if seg[2] & 1:
                break
        return bytes(data)

    def download(self, index: int, sub: int, data: bytes, ca: bool = False) -> bytes:
        """The last reply (the caller checks it)."""
        if len(data) <= 4 and not ca:
            cmd = 0x23 | (4 - len(data)) << 2
            return self.request(
                struct.pack("<HBHB", 0x2000, cmd, index, sub) + data.ljust(4, b"\0")
            )
        room = MBX - 16
        first, rest = data[:room], data[room:]
        cmd = 0x31 if ca else 0x21
        r = self.request(struct.pack("<HBHBI", 0x2000, cmd, index, sub, len(data)) + first)
        toggle = 0
        while rest and r[2] in (0x60, 0x20, 0x30):
            chunk, rest = rest[: MBX - 9], rest[MBX - 9 :]
            last = 0 if rest else 1
            if last and len(chunk) < 7:
                seg = struct.pack("<HB", 0x2000, toggle | (7 - len(chunk)) << 1 | 1) + chunk.ljust(
                    7, b"\0"
                )
            else:
                seg = struct.pack("<HB", 0x2000, toggle | last) + chunk
            r = self.request(seg)
            toggle ^= 0x10
        return r


def _check(reply: bytes) -> None:
    if reply[2] == 0x80:
        raise SdoAbortedError(struct.unpack_from("<I", reply, 6)[0], reply[1] >> 4)


class SdoAbortedError(Exception):
    def __init__(self, code: int, service: int):
        super().__init__(f"abort 0x{code:08X}, service {service}")
        self.code = code
        self.service = service


@pytest.fixture
def preop():
    bus, devs = ring(1)
    m = Master(bus)
    m.to_preop()
    return Client(m), bus.slaves[0], devs[0]


# ---- the mailbox handshake -------------------------------------------------------------------
def test_reading_an_empty_read_mailbox_is_refused(preop):
    c, _, _ = preop
    assert not c.full()
    assert c.m.fprd(S1, SM1, MBX) == (bytes(MBX), 0)


def test_a_write_is_served_at_once_and_a_full_read_empties_the_mailbox(preop):
    c, _, _ = preop
    assert c.send(struct.pack("<HBHBI", 0x2000, 0x40, 0x1018, 1, 0)) == 1
    assert c.m.fprd(S1, 0x0805, 1)[0] == b"\x00"  # write mailbox empty again
    assert c.full()
    part, wkc = c.m.fprd(S1, SM1, 16)  # not up to the last byte: stays full
    assert wkc == 1 and c.full()
    data, wkc = c.m.fprd(S1, SM1, MBX)
    assert wkc == 1 and data[:16] == part and not c.full()


def test_master_writes_to_sm_status_are_ignored(preop):
    c, _, _ = preop
    c.send(struct.pack("<HBHBI", 0x2000, 0x40, 0x1018, 1, 0))
    c.m.fpwr(S1, 0x080D, b"\x00\x01")  # status byte 0 (ignored), activate unchanged
    assert c.full()


def test_repeat_request_presents_the_last_message_again(preop):
    c, _, _ = preop
    first = c.request(struct.pack("<HBHBI", 0x2000, 0x40, 0x1018, 1, 0))
    assert not c.full()  # "lost" on the way back: SOEM toggles 0x080E bit 1
    status = struct.unpack("<H", c.m.fprd(S1, 0x080D, 2)[0])[0]
    c.m.fpwr(S1, 0x080D, struct.pack("<H", status ^ 0x0200))
    assert c.m.fprd(S1, 0x080F, 1)[0][0] & 0x02 == 0x02  # acknowledged
    got = c.receive()
    assert got is not None and got[1] == first


def test_repeat_after_a_lost_read_with_another_message_queued_behind(preop):
    """The lost read emptied SM1 and the next message (an emergency) moved in: the repeat
    presents the lost reply again and the emergency after it."""
    c, esc, _ = preop
    c.send(struct.pack("<HBHBI", 0x2000, 0x40, 0x1018, 1, 0))
    esc.send_emergency(0x2310, 0x03)
    lost = c.receive()
    assert lost is not None and lost[1][2] == 0x43 and c.full()  # the emergency is in SM1
    status = struct.unpack("<H", c.m.fprd(S1, 0x080D, 2)[0])[0]
    c.m.fpwr(S1, 0x080D, struct.pack("<H", status ^ 0x0200))
    assert c.receive() == lost
    emcy = c.receive()
    assert emcy is not None and emcy[1][:4] == struct.pack("<HH", 0x1000, 0x2310)
    assert c.receive() is None


def test_a_resent_mailbox_write_with_the_same_counter_is_not_served_twice(preop):
    c, _, _ = preop
    req = struct.pack("<HBHBI", 0x2000, 0x40, 0x1018, 1, 0)
    c.send(req, cnt=3)
    c.send(req, cnt=3)
    assert c.receive() is not None
    assert c.receive() is None


def test_unknown_mailbox_protocol_gets_a_mailbox_error(preop):
    c, _, _ = preop
    c.send(b"\x00" * 10, mtype=0x04)  # FoE
    got = c.receive()
    assert got == (0, struct.pack("<HH", 0x0001, 0x0002))


def test_init_clears_the_mailbox(preop):
    c, _, _ = preop
    c.send(struct.pack("<HBHBI", 0x2000, 0x40, 0x1018, 1, 0))
    c.m.request(S1, 0x01)
    assert not c.full()


# ---- SDO uploads -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "index, cmd, data",
    [
        (0x2001, 0x4F, b"\x07"),
        (0x2002, 0x4B, b"\x34\x12"),
        (0x2003, 0x43, b"\x78\x56\x34\x12"),
    ],
)
def test_expedited_upload_command_bytes(preop, index, cmd, data):
    c, _, _ = preop
    r = c.request(struct.pack("<HBHBI", 0x2000, 0x40, index, 0, 0))
    assert r[:6] == struct.pack("<HBHB", 0x3000, cmd, index, 0)
    assert r[6 : 6 + len(data)] == data and len(r) == 10


def test_normal_upload_carries_the_size(preop):
    c, _, _ = preop
    r = c.request(struct.pack("<HBHBI", 0x2000, 0x40, 0x1008, 0, 0))
    assert r[2] == 0x41 and struct.unpack_from("<I", r, 6)[0] == 15
    assert r[10:] == b"Tiny test slave"


def test_segmented_upload_of_300_bytes(preop):
    c, _, _ = preop
    r = c.request(struct.pack("<HBHBI", 0x2000, 0x40, 0x2000, 0, 0))
    assert r[2] == 0x41 and struct.unpack_from("<I", r, 6)[0] == 300
    assert len(r) == MBX - 6  # the first frame is full
    assert c.upload(0x2000, 0) == BLOB


def test_upload_segment_with_the_wrong_toggle_aborts(preop):
    c, _, _ = preop
    c.request(struct.pack("<HBHBI", 0x2000, 0x40, 0x2000, 0, 0))
    r = c.request(struct.pack("<HBHBI", 0x2000, 0x70, 0x2000, 0, 0))  # toggle 1 first
    assert (r[2], struct.unpack_from("<I", r, 6)[0]) == (0x80, 0x05030000)
    r = c.request(struct.pack("<HBHBI", 0x2000, 0x60, 0x2000, 0, 0))  # transfer gone
    assert struct.unpack_from("<I", r, 6)[0] == 0x05040001


def test_complete_access_uploads_have_the_ca_layouts(preop):
    c, _, _ = preop
    assert c.upload(0x1C00, 0, ca=True) == b"\x04\x00\x01\x02\x03\x04"
    assert c.upload(0x1C12, 0, ca=True)[:4] == b"\x01\x00\x00\x16"
    assert c.upload(0x1600, 0, ca=True)[:10] == b"\x02\x00" + struct.pack(
        "<II", 0x70000110, 0x70000220
    )
    assert c.upload(0x1C12, 1, ca=True)[:2] == b"\x00\x16"  # from sub 1: no sub 0


# ---- SDO downloads ---------------------------------------------------------------------------
def test_expedited_download_echoes_index_and_subindex(preop):
    c, _, dev = preop
    r = c.download(0x2002, 0, b"\xcd\xab")
    assert r == struct.pack("<HBHBI", 0x3000, 0x60, 0x2002, 0, 0)
    assert dev.od[0x2002] == 0xABCD


def test_normal_and_segmented_downloads(preop):
    c, _, dev = preop
    assert c.download(0x2000, 0, b"x" * 40)[2] == 0x60
    assert dev.od[0x2000] == "x" * 40
    new = bytes(reversed(BLOB))
    r = c.download(0x2000, 0, new)
    assert r[2] == 0x20 | 0x10  # the last segment's response, toggle 1 (two segments)
    assert c.upload(0x2000, 0) == new
    # a 5-byte last segment: unused bytes coded in the command
    r = c.download(0x2000, 0, new[: MBX - 16 + 5])
    assert r[2] & 0xE0 == 0x20 and c.upload(0x2000, 0) == new[: MBX - 16 + 5]


def test_complete_access_download_of_an_assignment(preop):
    c, _, dev = preop
    assert c.download(0x1C12, 0, struct.pack("<BxH", 1, 0x1600), ca=True)[2] == 0x60
    assert dev.od.rx_pdo_bytes() == 6


# ---- aborts and emergencies ------------------------------------------------------------------
@pytest.mark.parametrize(
    "op, code",
    [
        (lambda c: c.upload(0x5555, 0), 0x06020000),
        (lambda c: c.upload(0x1018, 9), 0x06090011),
        (lambda c: _check(c.download(0x2003, 0, b"\0\0\0\0")), 0x06010002),
        (lambda c: _check(c.download(0x2002, 0, b"\0\0\0\0")), 0x06070010),
        (
            lambda c: _check(c.request(struct.pack("<HBHBI", 0x2000, 0xE0, 0x1000, 0, 0))),
            0x05040001,
        ),
    ],
)
def test_aborts_use_service_2_and_their_codes(preop, op, code):
    c, _, _ = preop
    with pytest.raises(SdoAbortedError) as e:
        op(c)
    assert (e.value.code, e.value.service) == (code, 2)


def test_pdo_assignment_outside_preop_aborts():
    bus, _ = ring(1)
    m = Master(bus)
    m.to_op()
    with pytest.raises(SdoAbortedError) as e:
        _check(Client(m).download(0x1C12, 0, b"\0"))
    assert e.value.code == 0x08000022


def test_an_emergency_comes_ahead_of_the_next_reply(preop):
    c, esc, _ = preop
    esc.send_emergency(0x2310, 0x03, b"\x01\x02\x03\x04\x05")
    assert c.send(struct.pack("<HBHBI", 0x2000, 0x40, 0x1018, 1, 0)) == 1
    t, emcy = c.receive()
    assert t == 3 and emcy == struct.pack("<HHB", 0x1000, 0x2310, 0x03) + b"\x01\x02\x03\x04\x05"
    t, reply = c.receive()
    assert reply[2] == 0x43 and reply[6:10] == struct.pack("<I", 0x6A)


def test_the_device_gets_the_emergency_hook(preop):
    _, esc, dev = preop
    assert dev.emergency == esc.send_emergency
    with pytest.raises(ValueError, match="at most 5"):
        esc.send_emergency(0x1000, 0, bytes(6))


# ---- SDO information ---------------------------------------------------------------------------
def _info(c: Client, opcode: int, data: bytes) -> list[bytes]:
    """Send one SDO information request; all response fragments (as ecx_readODlist reads)."""
    assert c.send(struct.pack("<HBBH", 0x8000, opcode, 0, 0) + data) == 1
    out = []
    while (got := c.receive()) is not None:
        out.append(got[1])
        if not got[1][2] & 0x80:
            break
    return out


def test_sdo_info_object_list_comes_in_fragments(preop):
    c, _, dev = preop
    for k in range(120):  # enough objects for three fragments of a 128-byte mailbox
        dev.od.add(var(0x3000 + k, f"extra {k}", DataType.U8, Access.RW))
    frags = _info(c, 0x01, struct.pack("<H", 0x01))
    assert [f[2] for f in frags] == [0x82, 0x82, 0x02]
    assert [struct.unpack_from("<H", f, 4)[0] for f in frags] == [2, 1, 0]
    data = b"".join(f[6:] for f in frags)
    assert struct.unpack_from("<H", data)[0] == 0x01
    indexes = list(struct.unpack_from(f"<{(len(data) - 2) // 2}H", data, 2))
    assert indexes == sorted(dev.od.objects)


def test_sdo_info_descriptions(preop):
    c, _, _ = preop
    (d,) = _info(c, 0x03, struct.pack("<H", 0x1018))
    assert d[2] == 0x04
    assert struct.unpack_from("<HHBB", d, 6) == (0x1018, 0x0023, 4, 9)
    assert d[12:] == b"identity"
    (e,) = _info(c, 0x05, struct.pack("<HBB", 0x7000, 1, 7))
    assert e[2] == 0x06
    assert struct.unpack_from("<HBBHHH", e, 6) == (0x7000, 1, 7, 0x0006, 16, 0x003F | 0x0040)
    assert e[16:] == b"o1"
    (err,) = _info(c, 0x05, struct.pack("<HBB", 0x7000, 9, 7))
    assert err[2] == 0x07 and struct.unpack_from("<I", err, 6)[0] == 0x06090011
    (err,) = _info(c, 0x03, struct.pack("<H", 0x5555))
    assert struct.unpack_from("<I", err, 6)[0] == 0x06020000
