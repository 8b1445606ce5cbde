"""A real pysoem 1.1.13 master on a veth pair against the virtual bus (6 CiA 402 drives + the
Axia80, without physics): scan, PDO remap in the PO2SO hook, SAFE-OP, OP, process data, SDO
transfers of every kind, aborts, emergencies, DC, the SM watchdog and the ESC fault hooks.

Needs root (or CAP_NET_RAW + CAP_NET_ADMIN) and `ip`; skipped with the reason otherwise. The
responder runs in a forked process: pysoem holds the GIL in config_map/state_check, so a
responder thread in this process would never run.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import shutil
import socket
import struct
import subprocess
import threading
import time

import pytest

pysoem = pytest.importorskip("pysoem")

from backends.vbus.axia80 import DEVICE_NAME as AXIA_NAME  # noqa: E402
from backends.vbus.axia80 import Axia80  # noqa: E402
from backends.vbus.bus import Bus  # noqa: E402
from backends.vbus.cia402_drive import DEVICE_NAME as DRIVE_NAME  # noqa: E402
from backends.vbus.cia402_drive import RX_MAPPING, TX_MAPPING, Cia402Drive  # noqa: E402
from backends.vbus.esc import Esc  # noqa: E402
from backends.vbus.net import Responder  # noqa: E402
from backends.vbus.od import Access, DataType, var  # noqa: E402

AXIA_RX = [0x70100120, 0x70100220]
AXIA_TX = [0x60000120 + (k << 8) for k in range(6)] + [0x60100020, 0x60200020]
BLOB = bytes(32 + k % 95 for k in range(300))  # ASCII, 300 B: segmented over a 128-B mailbox
EMCY_INDEX = 0x2101  # writing it makes the slave send an emergency first


def _why_no_veth() -> str | None:
    if shutil.which("ip") is None:
        return "the `ip` command is missing"
    try:
        socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x88A4)).close()
    except PermissionError:
        return "raw sockets need root or CAP_NET_RAW"
    return None


_reason = _why_no_veth()
pytestmark = pytest.mark.skipif(_reason is not None, reason=_reason or "")


# ---- the emulator process -------------------------------------------------------------------
def _build_bus() -> Bus:
    drives = [Cia402Drive(f"a{k}", serial=k) for k in range(1, 7)]
    axia = Axia80()
    escs = [Esc(d, name=DRIVE_NAME, dc=True) for d in drives]
    escs.append(Esc(axia, name=AXIA_NAME, dc=False))
    for d in drives:  # test objects: a 300-byte blob and an emergency trigger
        d.od.add(var(0x2100, "blob", DataType.STRING, Access.RW, BLOB.decode()))
        d.od.objects[0x2100].subs[0].size = 300
    esc1 = escs[0]
    drives[0].od.add(
        var(
            EMCY_INDEX,
            "emergency trigger",
            DataType.U16,
            Access.RW,
            check=lambda code: esc1.send_emergency(code, 0x03, b"\x01\x02"),
        )
    )
    return Bus(escs)


def _serve(ifname: str, conn, stop) -> None:
    # a real-time responder, as on a commissioning PC (the box is shared and loaded)
    with contextlib.suppress(PermissionError, OSError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    bus = _build_bus()
    r = Responder(ifname, bus)

    def control() -> None:  # commands from the test: (what, *args) -> result
        while not stop.is_set():
            if not conn.poll(0.05):
                continue
            what, *args = conn.recv()
            with r.lock:
                if what == "stats":
                    conn.send(r.stats())
                elif what == "skip":
                    bus.slaves[args[0]].skip_logical(args[1])
                    conn.send(True)
                elif what == "drop":
                    r.drop_replies(*args)
                    conn.send(True)
                elif what == "dc":
                    for esc in bus.slaves[:6]:
                        esc.set_dc(args[0])
                    conn.send(True)
                elif what == "lost":
                    bus.slaves[args[0]].lost = args[1]
                    conn.send(True)
                elif what == "al_error":
                    bus.slaves[args[0]].force_al_error(args[1])
                    conn.send(True)

    threading.Thread(target=control, daemon=True).start()
    conn.send("ready")
    r.serve(stop, poll_s=0.05)


class Emulator:
    def __init__(self, ifname: str):
        ctx = mp.get_context("fork")
        self._conn, child = ctx.Pipe()
        self.stop = ctx.Event()
        self.proc = ctx.Process(target=_serve, args=(ifname, child, self.stop), daemon=True)
        self.proc.start()
        assert self._conn.poll(10) and self._conn.recv() == "ready"

    def call(self, *cmd):
        self._conn.send(cmd)
        assert self._conn.poll(5), f"emulator did not answer {cmd}"
        return self._conn.recv()

    def close(self) -> None:
        self.stop.set()
        self.proc.join(3)
        if self.proc.is_alive():
            self.proc.kill()


@pytest.fixture(scope="module")
def veth():
    tag = f"{os.getpid() % 100000}"
    master_if, slave_if = f"vmesc{tag}", f"vsesc{tag}"
    subprocess.run(
        ["ip", "link", "add", master_if, "type", "veth", "peer", "name", slave_if], check=True
    )
    try:
        for i in (master_if, slave_if):
            subprocess.run(["ip", "link", "set", i, "up"], check=True)
        yield master_if, slave_if
    finally:
        subprocess.run(["ip", "link", "del", master_if], check=False)


@pytest.fixture(scope="module")
def emulator(veth):
    e = Emulator(veth[1])
    yield e
    e.close()


@pytest.fixture(scope="module", autouse=True)
def _patient_timeouts():
    """Frame retry timeout 10 ms instead of 2 ms and mailbox-empty wait 200 ms instead of
    20 ms: on a loaded 2-core CI box a process can be off the CPU for tens of milliseconds.
    SOEM then gives up a mailbox write and, in a segmented upload, goes on with the next
    toggle bit, which a slave rightly aborts (0x05030000). Correctness is tested here;
    bench/bench_vbus.py measures the timing."""
    t = pysoem.settings.timeouts
    old = t.ret, t.tx_mailbox
    t.ret, t.tx_mailbox = 10_000, 200_000
    yield
    t.ret, t.tx_mailbox = old


@pytest.fixture
def master(veth, emulator):
    m = pysoem.Master()
    m.open(veth[0])
    yield m
    m.state = pysoem.INIT_STATE
    m.write_state()
    m.close()


# ---- helpers --------------------------------------------------------------------------------
def _remap(slave, assign: int, pdo: int, words: list[int]) -> None:
    """The master's PO2SO remap: 0x1C1x:00 = 0, mapping, 0x1C1x:01 = pdo, 0x1C1x:00 = 1."""
    slave.sdo_write(assign, 0, bytes([0]))
    slave.sdo_write(pdo, 0, bytes([0]))
    for k, w in enumerate(words, start=1):
        slave.sdo_write(pdo, k, struct.pack("<I", w))
    slave.sdo_write(pdo, 0, bytes([len(words)]))
    slave.sdo_write(assign, 1, struct.pack("<H", pdo))
    slave.sdo_write(assign, 0, bytes([1]))


def _hooks(m, drive_rx: list[int] = RX_MAPPING) -> None:
    def drive_hook(pos: int) -> None:
        s = m.slaves[pos]
        _remap(s, 0x1C12, 0x1600, drive_rx)
        _remap(s, 0x1C13, 0x1A00, TX_MAPPING)
        s.sdo_write(0x6060, 0, struct.pack("<b", 8))

    def axia_hook(pos: int) -> None:
        s = m.slaves[pos]
        _remap(s, 0x1C12, 0x1601, AXIA_RX)
        _remap(s, 0x1C13, 0x1A00, AXIA_TX)

    for k, s in enumerate(m.slaves):
        s.config_func = axia_hook if k == 6 else drive_hook


def _to_op(m, *, dc: bool = False, drive_rx: list[int] = RX_MAPPING) -> int:
    assert m.config_init() == 7
    _hooks(m, drive_rx)
    if dc:
        assert m.config_dc()
    size = m.config_map()
    assert m.state_check(pysoem.SAFEOP_STATE, 50_000) == pysoem.SAFEOP_STATE
    if dc:
        for s in m.slaves[:6]:
            s.dc_sync(True, 1_000_000)
    m.send_processdata()
    m.receive_processdata(2000)
    m.state = pysoem.OP_STATE
    m.write_state()
    assert m.state_check(pysoem.OP_STATE, 50_000) == pysoem.OP_STATE
    return size


def _cycles(m, n: int) -> list[int]:
    """n process-data exchanges; the receive waits up to 10 ms (see _patient_timeouts)."""
    out = []
    for _ in range(n):
        m.send_processdata()
        out.append(m.receive_processdata(10_000))
    return out


# ---- tests ----------------------------------------------------------------------------------
def test_scan_finds_seven_slaves_with_their_identities(master):
    assert master.config_init() == 7
    ids = [(s.man, s.id, s.rev, s.name) for s in master.slaves]
    assert ids[:6] == [(0x6A, 0x00524D47, 0x00010000, DRIVE_NAME)] * 6
    assert ids[6] == (0x732, 0x26483053, 0x00000001, AXIA_NAME)
    master.read_state()
    assert [s.state for s in master.slaves] == [pysoem.PREOP_STATE] * 7


def test_op_and_1000_cycles_at_full_wkc(master):
    size = _to_op(master)
    assert size == 244
    assert master.expected_wkc == 21
    assert [len(s.output) for s in master.slaves] == [14] * 6 + [8]
    assert [len(s.input) for s in master.slaves] == [20] * 6 + [32]
    master.slaves[2].output = struct.pack("<HiihbB", 0x0006, 12345, 0, 0, 8, 0)
    wkcs = _cycles(master, 1000)
    assert wkcs.count(21) == 1000
    # outputs reach the slave's SM2 (the drive echoes the mode in 0x6061 only with physics;
    # here the OD holds the received controlword)
    assert master.slaves[2].sdo_read(0x6040, 0) == struct.pack("<H", 0x0006)


def test_remap_in_po2so_hook_changes_the_image(master):
    short_rx = [*RX_MAPPING[:2], RX_MAPPING[4], RX_MAPPING[5]]  # CW, target, mode, pad: 8 B
    size = _to_op(master, drive_rx=short_rx)
    assert [len(s.output) for s in master.slaves] == [8] * 6 + [8]
    assert size == 244 - 6 * 6
    assert _cycles(master, 10) == [21] * 10


def test_sdo_transfers_of_every_kind(master):
    assert master.config_init() == 7
    s = master.slaves[0]
    assert s.sdo_read(0x1018, 1) == struct.pack("<I", 0x6A)  # expedited, 4 B
    assert len(s.sdo_read(0x6060, 0)) == 1  # expedited, 1 B
    assert s.sdo_read(0x1008, 0) == DRIVE_NAME.encode()  # normal
    assert s.sdo_read(0x2100, 0, 512) == BLOB  # segmented upload
    s.sdo_write(0x6060, 0, struct.pack("<b", 8))  # expedited download
    assert s.sdo_read(0x6060, 0) == b"\x08"
    new = bytes(reversed(BLOB))
    s.sdo_write(0x2100, 0, new)  # segmented download (300 B over a 128-B mailbox)
    assert s.sdo_read(0x2100, 0, 512) == new
    s.sdo_write(0x2100, 0, new[:40])  # normal download
    assert s.sdo_read(0x2100, 0, 512) == new[:40]
    # complete access: 0x1C12 = [n, pad, u16 ...], 0x1C00 = [4, pad, 1, 2, 3, 4]
    assert s.sdo_read(0x1C12, 0, ca=True)[:4] == b"\x01\x00\x00\x16"
    assert s.sdo_read(0x1C00, 0, ca=True) == b"\x04\x00\x01\x02\x03\x04"
    s.sdo_write(0x1C12, 0, struct.pack("<BxH", 1, 0x1600), ca=True)
    assert s.sdo_read(0x1C12, 1) == b"\x00\x16"


def test_sdo_aborts_reach_pysoem_with_their_codes(master):
    assert master.config_init() == 7
    s = master.slaves[6]
    for call, code in (
        (lambda: s.sdo_read(0x5555, 0), 0x06020000),
        (lambda: s.sdo_read(0x2021, 0x99), 0x06090011),
        (lambda: s.sdo_write(0x2021, 0x37, struct.pack("<i", 5)), 0x06010002),
        (lambda: s.sdo_write(0x7010, 1, b"\x01\x00"), 0x06070010),
    ):
        with pytest.raises(pysoem.SdoError) as e:
            call()
        assert e.value.abort_code == code
    assert s.sdo_read(0x2021, 0x37) == struct.pack("<i", 1_000_000)  # the mailbox still works


def test_sdo_information_lists_the_dictionary(master):
    """pysoem's slave.od (SDO information: object list, descriptions, entries)."""
    assert master.config_init() == 7
    od = {o.index: o for o in master.slaves[6].od}
    assert {0x1000, 0x1018, 0x1C12, 0x1C13, 0x2021, 0x6000, 0x7010} <= set(od)
    ident = od[0x1018]
    assert (ident.name, ident.object_code, len(ident.entries)) == (b"identity", 9, 5)
    assert ident.entries[1].name == b"vendor id"
    cpf = od[0x2021].entries[0x37]
    assert (cpf.name, cpf.data_type, cpf.bit_length) == (b"counts per force", 4, 32)
    assert cpf.obj_access & 0x3F == 0x07  # readable in every state, never writable
    assert od[0x6000].entries[1].obj_access & 0x80  # TxPDO mappable
    assert od[0x1000].obj_access & 0x3F == 0x07 and od[0x1000].data_type == 7  # a U32 VAR


def test_pdo_assignment_outside_preop_is_refused(master):
    _to_op(master)
    with pytest.raises(pysoem.SdoError) as e:
        master.slaves[0].sdo_write(0x1C12, 0, b"\x00")
    assert e.value.abort_code == 0x08000022


def test_emergency_is_delivered_ahead_of_the_sdo_reply(master):
    assert master.config_init() == 7
    got = []
    master.slaves[0].add_emergency_callback(got.append)
    master.slaves[0].sdo_write(EMCY_INDEX, 0, struct.pack("<H", 0x2310))
    assert [(e.error_code, e.error_reg, e.b1, e.w1) for e in got] == [(0x2310, 0x03, 1, 2)]
    assert master.slaves[0].sdo_read(0x1018, 2) == struct.pack("<I", 0x00524D47)


def test_dc_on(master):
    _to_op(master, dc=True)
    assert _cycles(master, 200).count(21) == 200
    t0 = master.dc_time
    time.sleep(0.01)
    _cycles(master, 1)
    assert 5e6 < master.dc_time - t0 < 1e9  # the reference clock follows wall time [ns]


def test_dc_off(master, emulator):
    emulator.call("dc", False)
    try:
        size = _to_op(master)
        assert not master.config_dc()
        assert size == 244
        assert _cycles(master, 100).count(21) == 100
        assert master.dc_time == 0  # a bare LRW: no FRMW carries the reference time
    finally:
        emulator.call("dc", True)


@pytest.mark.parametrize("transfer", ["expedited", "segmented"])
def test_a_lost_reply_anywhere_in_an_sdo_is_recovered(master, emulator, transfer):
    """Drop the k-th reply of an SDO upload for every k: SOEM resends (a repeated mailbox
    write is not served twice) or asks for a repeat (the last message comes again)."""
    assert master.config_init() == 7
    s = master.slaves[1]
    read = (
        (lambda: s.sdo_read(0x1018, 2))
        if transfer == "expedited"
        else lambda: s.sdo_read(0x2100, 0, 512)
    )
    want = read()
    for k in range(14 if transfer == "segmented" else 6):
        emulator.call("drop", 1, k)
        assert read() == want, f"reply {k} lost"
    emulator.call("drop", 0)
    assert s.sdo_read(0x1008, 0) == DRIVE_NAME.encode()


def test_sm_watchdog_then_recovery_by_ack(master):
    _to_op(master)
    _cycles(master, 10)
    time.sleep(0.15)  # no process data for > 100 ms
    _cycles(master, 1)
    assert master.read_state() == pysoem.SAFEOP_STATE
    assert [s.state for s in master.slaves] == [pysoem.SAFEOP_STATE | pysoem.STATE_ERROR] * 7
    assert {s.al_status for s in master.slaves} == {0x001B}
    assert _cycles(master, 1) == [7]  # outputs stopped: inputs only
    master.state = pysoem.SAFEOP_STATE | pysoem.STATE_ACK
    master.write_state()
    assert master.state_check(pysoem.SAFEOP_STATE, 50_000) == pysoem.SAFEOP_STATE
    master.state = pysoem.OP_STATE
    master.write_state()
    assert master.state_check(pysoem.OP_STATE, 50_000) == pysoem.OP_STATE
    assert _cycles(master, 20) == [21] * 20


def test_reconfig_of_a_slave_in_error_brings_it_back(master, emulator):
    """The check thread's path for a slave that is not SAFE-OP+ERROR-ackable: reconfig()
    (INIT, SMs, PRE-OP, the PO2SO hook again, SAFE-OP, FMMUs), then OP."""
    _to_op(master)
    emulator.call("al_error", 2, 0x0050)  # an EEPROM error, say
    _cycles(master, 1)
    s = master.slaves[2]
    assert s.reconfig(500_000) == pysoem.SAFEOP_STATE
    s.state = pysoem.OP_STATE
    s.write_state()
    assert s.state_check(pysoem.OP_STATE, 50_000) == pysoem.OP_STATE
    assert _cycles(master, 10) == [21] * 10


def test_malformed_frames_are_dropped_and_counted(veth, emulator):
    before = emulator.call("stats")["malformed"]
    with socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x88A4)) as s:
        s.bind((veth[0], 0x88A4))
        head = b"\xff" * 6 + b"\x01" * 6 + b"\x88\xa4"
        s.send(head + b"\xff\x1f" + bytes(20))  # length runs past the frame
        s.send(head + b"\x0c\x20" + bytes(12))  # EtherCAT type 2
    deadline = time.monotonic() + 2
    while emulator.call("stats")["malformed"] < before + 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert emulator.call("stats")["malformed"] == before + 2


def test_fault_hooks_short_wkc_dropped_frames_lost_slave_al_error(master, emulator):
    _to_op(master)
    emulator.call("skip", 3, 5)
    assert _cycles(master, 7) == [18] * 5 + [21] * 2
    emulator.call("drop", 1)
    assert _cycles(master, 2) == [-1, 21]
    emulator.call("al_error", 6, 0x001A)
    _cycles(master, 1)
    master.read_state()
    assert master.slaves[6].state == pysoem.SAFEOP_STATE | pysoem.STATE_ERROR
    assert master.slaves[6].al_status == 0x001A
    emulator.call("lost", 4, True)
    assert _cycles(master, 1) == [21 - 3 - 2]  # slave 5 gone, the Axia80 inputs only
    with pytest.raises(pysoem.WkcError):
        master.slaves[4].sdo_read(0x1018, 1)
    emulator.call("lost", 4, False)
    stats = emulator.call("stats")
    assert stats["frames"] > 0 and stats["processing_median_us"] > 0
