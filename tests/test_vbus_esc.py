"""The ESC and the ring without a network: datagrams and WKC per command, registers, the AL
state machine and its codes, the SII as SOEM reads it, FMMUs and logical addressing, DC
registers, the SM watchdog and the fault hooks (vbus-emulator.md sections 2-9)."""

from __future__ import annotations

import struct

import pytest
from vbus_master import RX_BYTES, STATION0, FakeClock, Master, ring

from backends.vbus import frame, sii
from backends.vbus.frame import Cmd, FrameError, wkc_increment

S1, S2 = STATION0, STATION0 + 1


# ---- frames and WKC rules --------------------------------------------------------------------
def test_parse_gives_every_datagram_with_its_offsets():
    f = frame.build([(Cmd.FPRD, 0x1001, 0x0130, 6), (Cmd.LRW, 0x0000, 0x0001, b"\x01\x02")])
    a, b = frame.parse(f)
    assert (a.cmd, a.adp, a.ado, a.length) == (Cmd.FPRD, 0x1001, 0x0130, 6)
    assert (b.cmd, b.logical_address, b.length) == (Cmd.LRW, 0x00010000, 2)
    assert a.offset == 16 and b.offset == a.wkc_offset + 2
    assert b.wkc_offset + 2 == len(f)


@pytest.mark.parametrize(
    "mutate, why",
    [
        (lambda f: f.__setitem__(12, 0x08), "EtherType"),
        (lambda f: f.__setitem__(15, 0x20), "header type"),
        (lambda f: f.__setitem__(14, 0xFF), "runs past"),
        (lambda f: f.__delitem__(slice(20, None)), "too short"),
    ],
)
def test_malformed_frames_are_refused(mutate, why):
    f = frame.build([(Cmd.BRD, 0, 0, 2)])
    mutate(f)
    with pytest.raises(FrameError, match=why):
        frame.parse(f)


@pytest.mark.parametrize(
    "cmd, read_ok, write_ok, inc",
    [
        (Cmd.APRD, True, False, 1),
        (Cmd.FPWR, False, True, 1),
        (Cmd.BRD, True, False, 1),
        (Cmd.LRD, True, False, 1),
        (Cmd.LWR, False, True, 1),
        (Cmd.LRW, True, True, 3),
        (Cmd.LRW, False, True, 2),
        (Cmd.LRW, True, False, 1),
        (Cmd.FPRW, True, True, 3),
        (Cmd.APRD, False, False, 0),
        (Cmd.APRD, False, True, 0),  # a read command never counts a write
    ],
)
def test_wkc_rules_of_esc_table_5(cmd, read_ok, write_ok, inc):
    assert wkc_increment(cmd, read_ok, write_ok) == inc


# ---- addressing ------------------------------------------------------------------------------
def test_brd_counts_the_slaves_and_ors_their_registers():
    bus, _ = ring(3)
    data, wkc, adp = Master(bus).do(Cmd.BRD, 0, 0x0000, 2)
    assert wkc == 3  # SOEM's slave count
    assert data == b"\x11\x02"  # ESC type | revision
    assert adp == 3


def test_station_addresses_by_auto_increment_then_configured_access():
    bus, _ = ring(3)
    m = Master(bus)
    m.assign_stations()
    for k in range(3):
        data, wkc, adp = m.do(Cmd.APRD, -k, 0x0010, 2)
        assert (struct.unpack("<H", data)[0], wkc) == (STATION0 + k, 1)
        assert adp == (3 - k) & 0xFFFF
    assert m.fprd(STATION0 + 2, 0x0010, 2) == (struct.pack("<H", STATION0 + 2), 1)
    assert m.fprd(0x2000, 0x0010, 2) == (b"\0\0", 0)  # nobody answers
    m.do(Cmd.APWR, -2, 0x0010, struct.pack("<H", STATION0))
    assert m.fprd(STATION0, 0x0000, 1) == (b"\x11", 2)  # a duplicate address: both answer


def test_read_write_commands_return_the_old_value_and_store_the_new():
    bus, _ = ring(3)
    m = Master(bus)
    m.assign_stations()
    alias = 0x0012  # a plain read/write register
    m.fpwr(S1, alias, b"\x05\x00")
    assert m.do(Cmd.FPRW, S1, alias, b"\x07\x00")[:2] == (b"\x05\x00", 3)
    assert m.do(Cmd.APRW, -1, alias, b"\x09\x00")[:2] == (b"\x00\x00", 3)
    # BRW: each slave ORs its register into the data and stores the data as it arrived there
    data, wkc, _ = m.do(Cmd.BRW, 0, alias, b"\x10\x00")
    assert (data, wkc) == (b"\x1f\x00", 9)
    assert [m.fprd(s, alias, 2)[0][0] for s in m.stations()] == [0x10, 0x17, 0x1F]
    m.fpwr(S1, alias, b"\x2a\x00")
    data, wkc, _ = m.do(Cmd.ARMW, 0, alias, 2)  # slave 1 reads, the others take its value
    assert (data, wkc) == (b"\x2a\x00", 3)
    assert [m.fprd(s, alias, 2)[0] for s in m.stations()] == [b"\x2a\x00"] * 3


def test_read_only_registers_keep_their_values():
    bus, _ = ring(1)
    m = Master(bus)
    m.assign_stations()
    before = m.fprd(S1, 0x0000, 0x10)[0]
    assert m.fpwr(S1, 0x0000, bytes(0x10)) == 1  # the write is answered ...
    assert m.fprd(S1, 0x0000, 0x10)[0] == before  # ... and ignored
    m.fpwr(S1, 0x0130, b"\x08\x00\x00\x00\x1b\x00")
    assert m.al(S1) == (0x01, 0x0000)
    assert m.u16(S1, 0x0110) == 0x5611  # the last slave of the ring: port 0 only


def test_dl_status_and_features_describe_the_ring_and_dc():
    bus, _ = ring(2, dc=False)
    m = Master(bus)
    m.assign_stations()
    assert [m.u16(s, 0x0110) for s in (S1, S2)] == [0x5A31, 0x5611]
    assert m.u16(S1, 0x0008) == 0x01C8
    bus, _ = ring(1, dc=True)
    m = Master(bus)
    m.assign_stations()
    assert m.u16(S1, 0x0008) == 0x01CC


# ---- AL state machine ------------------------------------------------------------------------
def test_preop_needs_the_mailbox_sync_managers():
    bus, devs = ring(1)
    m = Master(bus)
    m.assign_stations()
    m.request(S1, 0x02)
    assert m.al(S1) == (0x11, 0x0016)  # INIT + error, invalid mailbox configuration
    m.fpwr(S1, 0x0800, struct.pack("<HHBBBB", 0x1000, 128, 0x26, 0, 1, 0) * 2)
    m.request(S1, 0x02)
    assert m.al(S1) == (0x11, 0x0016)  # ignored until acknowledged
    m.fpwr(S1, 0x0808, struct.pack("<HHBBBB", 0x1080, 128, 0x22, 0, 1, 0))
    m.request(S1, 0x12)  # PRE-OP + ack
    assert m.al(S1) == (0x02, 0x0000)
    assert devs[0].events == [("state", 2)]
    assert devs[0].od.al_state == 2


@pytest.mark.parametrize(
    "request_, status, code",
    [
        (0x08, 0x12, 0x0011),  # PRE-OP -> OP: invalid state change
        (0x03, 0x12, 0x0013),  # BOOT: not supported
        (0x05, 0x12, 0x0012),  # no such state
        (0x01, 0x01, 0x0000),  # INIT always
    ],
)
def test_requests_from_preop(request_, status, code):
    bus, _ = ring(1)
    m = Master(bus)
    m.to_preop()
    m.request(S1, request_)
    assert m.al(S1) == (status, code)


def test_safeop_checks_the_sm_lengths_against_the_pdo_mapping():
    bus, devs = ring(1)
    m = Master(bus)
    m.to_preop()
    m.map_process_data(rx=RX_BYTES + 2)
    m.request(S1, 0x04)
    assert m.al(S1) == (0x12, 0x001D)  # invalid output configuration
    m.map_process_data(tx=4)
    m.request(S1, 0x14)
    assert m.al(S1) == (0x12, 0x001E)  # invalid input configuration
    # remap the outputs to 0x7000:01 only (2 B), then SM2 = 2 B is right
    od = devs[0].od
    od.download(0x1C12, 0, b"\x00", False)
    od.download(0x1600, 0, b"\x00", False)
    od.download(0x1600, 0, b"\x01", False)
    od.download(0x1C12, 0, b"\x01", False)
    m.map_process_data(rx=2)
    m.request(S1, 0x14)
    assert m.al(S1) == (0x04, 0x0000)
    # entering SAFE-OP filled the inputs once
    assert devs[0].events[-2:] == [("inputs", 0), ("state", 4)]


def test_the_device_can_refuse_a_transition_with_its_code():
    bus, devs = ring(1)
    devs[0].refuse[4] = 0x0030  # invalid DC sync configuration
    m = Master(bus)
    m.to_preop()
    m.map_process_data()
    m.request(S1, 0x04)
    assert m.al(S1) == (0x12, 0x0030)


def test_op_and_back_down_report_every_state():
    bus, devs = ring(1)
    m = Master(bus)
    m.to_op()
    assert m.al(S1) == (0x08, 0)
    m.request(S1, 0x04)
    m.request(S1, 0x02)
    m.request(S1, 0x01)
    states = [e[1] for e in devs[0].events if e[0] == "state"]
    assert states == [2, 4, 8, 4, 2, 1]


def test_forced_al_error_and_its_acknowledge():
    bus, _ = ring(2)
    m = Master(bus)
    m.to_op()
    bus.slaves[1].force_al_error(0x001A)
    assert m.al(S2) == (0x14, 0x001A)
    m.request(S2, 0x08)
    assert m.al(S2) == (0x14, 0x001A)  # not without an ack
    m.request(S2, 0x14)
    assert m.al(S2) == (0x04, 0x0000)
    m.request(S2, 0x08)
    assert m.al(S2) == (0x08, 0x0000)
    bus.slaves[1].force_al_error(0x001A)
    m.request(S2, 0x01)  # INIT is always served and clears the error (SOES ESC_state)
    assert m.al(S2) == (0x01, 0x0000)


def test_brd_of_al_status_ors_the_states():
    bus, _ = ring(2)
    m = Master(bus)
    m.to_preop()
    bus.slaves[1].force_al_error(0x001A, state=2)
    data, wkc, _ = m.do(Cmd.BRD, 0, 0x0130, 2)
    assert (data, wkc) == (b"\x12\x00", 2)


# ---- SII EEPROM ------------------------------------------------------------------------------
def _eeprom_read(m: Master, station: int, word: int) -> tuple[bytes, int]:
    """As ecx_readeeprom1/2: start the read, poll the status, fetch 4 or 8 bytes."""
    m.fpwr(station, 0x0502, struct.pack("<HHH", 0x0100, word, 0))
    status = m.u16(station, 0x0502)
    n = 8 if status & 0x0040 else 4
    return m.fprd(station, 0x0508, n)[0], status


@pytest.mark.parametrize("eight", [True, False])
def test_eeprom_interface_serves_identity_and_mailbox_words(eight):
    bus, _ = ring(1, eeprom_8byte=eight)
    m = Master(bus)
    m.assign_stations()
    data, status = _eeprom_read(m, S1, 0x08)
    assert status == (0x0040 if eight else 0)  # no busy, no error bits, bit 6 constant
    assert len(data) == (8 if eight else 4)
    assert struct.unpack_from("<I", data)[0] == 0x6A
    words = {}
    for w in (0x0A, 0x0C, 0x0E, 0x18, 0x1A, 0x1C):
        data, _ = _eeprom_read(m, S1, w)
        words[w] = struct.unpack_from("<I", data)[0]
    assert words[0x0A] == 0x00524D47 and words[0x0C] == 0x00010000 and words[0x0E] == 1
    assert words[0x18] == 0x0080_1000 and words[0x1A] == 0x0080_1080
    assert words[0x1C] & 0xFFFF == 0x0004  # CoE
    assert _eeprom_read(m, S1, 0x7FFF)[0][:4] == b"\xff" * 4  # past the end: erased


def test_eeprom_write_command_stores_a_word():
    bus, _ = ring(1)
    m = Master(bus)
    m.assign_stations()
    m.fpwr(S1, 0x0508, b"\xaa\x55")
    m.fpwr(S1, 0x0502, struct.pack("<HHH", 0x0201, 0x0E, 0))
    assert _eeprom_read(m, S1, 0x0E)[0][:2] == b"\xaa\x55"


def test_sii_categories_as_soem_walks_them():
    d = sii.SiiDescription(0x732, 0x26483053, 1, name="Axia80-M20", serial=7)
    img = sii.build_sii(d)
    assert sii.word(img, 0x08) == 0x732 and sii.word(img, 0x0A) == 0x3053
    assert sii.strings(img)[0] == "Axia80-M20"  # string #1 = the name
    cats = sii.categories(img)
    assert cats[sii.CAT_GENERAL][3] == 1 and cats[sii.CAT_GENERAL][5] == 0x23
    assert len(cats[sii.CAT_GENERAL]) == 32
    syncm = [struct.unpack_from("<HHBBBB", cats[sii.CAT_SYNCM], 8 * k) for k in range(4)]
    assert syncm == [
        (0x1000, 128, 0x26, 0, 1, 1),
        (0x1080, 128, 0x22, 0, 1, 2),
        (0x1100, 0, 0x64, 0, 1, 3),
        (0x1400, 0, 0x20, 0, 1, 4),
    ]
    assert sii.CAT_TXPDO not in cats
    assert sii.crc8(img[:14]) == img[14]
    assert len(img) == sii.EEPROM_BYTES


def test_sii_pdo_categories_and_flags():
    pdo = sii.PdoSpec(0x1A00, 3, (sii.PdoEntrySpec(0x6000, 1, 16), sii.PdoEntrySpec(0, 0, 8)))
    d = sii.SiiDescription(1, 2, 3, name="x", mailbox=None, tx_pdos=(pdo,), not_lrw=True)
    img = sii.build_sii(d)
    cats = sii.categories(img)
    assert sii.word(img, 0x18) == 0 and sii.word(img, 0x1C) == 0
    assert cats[sii.CAT_GENERAL][5] == 0 and cats[sii.CAT_GENERAL][11] == 0x02
    t = cats[sii.CAT_TXPDO]
    assert struct.unpack_from("<HBB", t, 0) == (0x1A00, 2, 3)
    assert [t[8 + 5], t[16 + 5]] == [16, 8]  # entry bits
    with pytest.raises(ValueError, match=r"1\.\.40"):
        sii.SiiDescription(1, 2, 3, name="n" * 41)


# ---- FMMUs and logical addressing --------------------------------------------------------------
def test_lrw_in_op_writes_outputs_reads_inputs_and_runs_the_cycle_after_the_reply():
    order = []
    bus, devs = ring(2, on_cycle=lambda: order.append("cycle"))
    m = Master(bus)
    m.to_op()
    for d in devs:
        d.events.clear()
        d.samples = 5
    out = bytes(range(1, 7)) + bytes(range(11, 17))
    data, wkc = m.lrw(0, out + bytes(12))
    assert wkc == 6
    assert data[:12] == out  # outputs echoed unchanged
    assert data[12:] == struct.pack("<HI", 0xBEEF, 0) * 2  # inputs of the previous cycle
    assert devs[0].events[0] == ("outputs", out[:6])
    assert devs[1].events[0] == ("outputs", out[6:])
    assert [e[0] for e in devs[0].events] == ["outputs", "inputs"]
    assert order == ["cycle"]
    data, _ = m.lrw(0, out + bytes(12))
    assert data[12:] == struct.pack("<HI", 0xBEEF, 5) * 2  # refreshed after the cycle


def test_logical_wkc_by_state_and_command():
    bus, _ = ring(2)
    m = Master(bus)
    m.to_preop()
    m.map_process_data()
    assert m.lrw(0, bytes(24))[1] == 0  # PRE-OP: SMs deactivated by the PDI
    for s in m.stations():
        m.request(s, 0x04)
    assert m.lrw(0, bytes(24))[1] == 6  # SAFE-OP: outputs accepted (SOES behaviour)
    for s in m.stations():
        m.request(s, 0x08)
    assert m.lrw(0, bytes(24), Cmd.LRD)[1] == 2
    assert m.lrw(0, bytes(24), Cmd.LWR)[1] == 2
    assert m.lrw(3, bytes(6))[1] == 2 + 2  # [3, 9): outputs of slaves 1 and 2
    assert m.lrw(9, bytes(6))[1] == 2 + 1  # [9, 15): outputs of slave 2, inputs of slave 1
    assert m.lrw(100, bytes(8))[1] == 0  # nothing mapped there


def test_safeop_without_outputs_counts_inputs_only():
    bus, _ = ring(1, outputs_in_safeop=False)
    m = Master(bus)
    m.to_preop()
    m.map_process_data()
    m.request(S1, 0x04)
    assert m.lrw(0, bytes(12))[1] == 1


def test_partial_lrd_reads_the_overlap_only():
    bus, devs = ring(2)
    m = Master(bus)
    m.to_op()
    devs[1].samples = 0x01020304
    m.lrw(0, bytes(24))
    data, wkc = m.lrw(12 + 6 + 2, bytes(4), Cmd.LRD)  # slave 2's U32 input
    assert (data, wkc) == (struct.pack("<I", 0x01020304), 1)


def test_skip_logical_shortens_the_wkc_for_n_cycles():
    bus, _ = ring(2)
    m = Master(bus)
    m.to_op()
    bus.slaves[0].skip_logical(2)
    assert [m.lrw(0, bytes(24))[1] for _ in range(4)] == [3, 3, 6, 6]


def test_a_lost_slave_answers_nothing_but_passes_the_frame_on():
    bus, _ = ring(3)
    m = Master(bus)
    m.to_op()
    bus.slaves[1].lost = True
    assert m.fprd(S2, 0x0130, 2)[1] == 0
    assert m.do(Cmd.BRD, 0, 0x0000, 2)[1] == 2
    assert m.do(Cmd.APRD, -2, 0x0010, 2)[:2] == (struct.pack("<H", STATION0 + 2), 1)
    assert m.lrw(0, bytes(36))[1] == 6
    bus.slaves[1].lost = False
    assert m.lrw(0, bytes(36))[1] == 9


# ---- distributed clocks ----------------------------------------------------------------------
def test_dc_latch_offset_and_system_time():
    clock = FakeClock(5_000_000)
    bus, _ = ring(2, clock=clock)
    m = Master(bus)
    m.assign_stations()
    m.do(Cmd.BWR, 0, 0x0910, bytes(4))  # SOEM's reset write: must not reset the clock
    m.do(Cmd.BWR, 0, 0x0900, bytes(4))  # latch
    t0, t1 = struct.unpack("<II", m.fprd(S1, 0x0900, 8)[0])
    assert t0 == 5_000_000 and t1 > t0  # port 1 sees the frame come back later
    assert struct.unpack("<I", m.fprd(S2, 0x0904, 4)[0])[0] == 0  # last slave: port 1 closed
    rx = struct.unpack("<Q", m.fprd(S1, 0x0918, 8)[0])[0]
    offset = 700_000_000_000 - rx
    m.fpwr(S1, 0x0920, struct.pack("<q", offset))
    clock.t += 1_000
    st = struct.unpack("<Q", m.fprd(S1, 0x0910, 8)[0])[0]
    assert st == clock.t + offset
    for ado, v in ((0x0981, b"\x03"), (0x09A0, struct.pack("<I", 1_000_000))):
        m.fpwr(S1, ado, v)
        assert m.fprd(S1, ado, len(v))[0] == v  # SYNC0 settings are stored


def test_frmw_reads_the_reference_clock_and_the_others_take_it():
    clock = FakeClock(123_456_789)
    bus, _ = ring(3, clock=clock)
    m = Master(bus)
    m.assign_stations()
    data, wkc, _ = m.do(Cmd.FRMW, S1, 0x0910, 8)
    assert struct.unpack("<Q", data)[0] == 123_456_789
    assert wkc == 3


# ---- SM watchdog -----------------------------------------------------------------------------
def test_sm_watchdog_drops_to_safeop_error_and_ack_recovers():
    clock = FakeClock()
    bus, devs = ring(2, clock=clock)
    m = Master(bus)
    m.to_op()
    assert bus.slaves[0].watchdog_ns() == 100_000_000  # 0x03E8 x (0x09C2 + 2) x 40 ns
    for _ in range(3):
        clock.t += 90_000_000  # process data every 90 ms: fine
        assert m.lrw(0, bytes(24))[1] == 6
    clock.t += 150_000_000
    assert m.lrw(0, bytes(24))[1] == 2  # checked on arrival: outputs stopped, inputs still
    for s in (S1, S2):
        assert m.al(s) == (0x14, 0x001B)
        assert m.fprd(s, 0x0440, 3)[0] == b"\x00\x00\x01"  # expired, counter 1
    assert ("state", 4) in devs[0].events
    for s in (S1, S2):
        m.request(s, 0x14)
        m.request(s, 0x08)
        assert m.al(s) == (0x08, 0)
    assert m.lrw(0, bytes(24))[1] == 6


def test_sm_watchdog_time_comes_from_the_registers_and_zero_switches_it_off():
    clock = FakeClock()
    bus, _ = ring(1, clock=clock)
    m = Master(bus)
    m.to_preop()
    m.fpwr(S1, 0x0420, struct.pack("<H", 50))  # 5 ms
    m.map_process_data()
    m.request(S1, 0x04)
    m.request(S1, 0x08)
    clock.t += 6_000_000
    m.lrw(0, bytes(12))
    assert m.al(S1) == (0x14, 0x001B)
    m.fpwr(S1, 0x0420, b"\0\0")
    m.request(S1, 0x14)
    m.request(S1, 0x08)
    clock.t += 10_000_000_000
    assert m.lrw(0, bytes(12))[1] == 3
    assert m.al(S1) == (0x08, 0)
