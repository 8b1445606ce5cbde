"""Timing of the virtual EtherCAT bus protocol core (no physics: the devices' PDO pack/unpack
only), on the bus of the contract: 6 CiA 402 drives + the Axia80, 244-byte LRW.

1. In process: Bus.process + after_reply per process-data frame (LRW, and LRW + FRMW as with
   DC), against a baseline measured in the same run: parsing the frame and copying it (what
   any responder must do at least).
2. On a veth pair (needs root/CAP_NET_RAW): pysoem 1.1.13 send_processdata +
   receive_processdata round trip against the emulator in its own process, then against a
   bare echo responder (receive, send back unchanged) on the same interface, with the
   emulator's own receive-to-sent processing time.

Run: python bench/bench_vbus.py [--cycles N] [--rt]. Prints medians, p99s and ratios;
asserts nothing. --rt runs both responders under SCHED_FIFO 50 (as on a commissioning PC).
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing as mp
import os
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from vbus_master import Master  # noqa: E402

from backends.vbus import frame  # noqa: E402
from backends.vbus.axia80 import DEVICE_NAME as AXIA_NAME  # noqa: E402
from backends.vbus.axia80 import Axia80  # noqa: E402
from backends.vbus.bus import Bus  # noqa: E402
from backends.vbus.cia402_drive import DEVICE_NAME as DRIVE_NAME  # noqa: E402
from backends.vbus.cia402_drive import Cia402Drive  # noqa: E402
from backends.vbus.esc import Esc  # noqa: E402
from backends.vbus.frame import Cmd  # noqa: E402

RX = [14] * 6 + [8]
TX = [20] * 6 + [32]
IOMAP = sum(RX) + sum(TX)


def build_bus() -> Bus:
    escs = [Esc(Cia402Drive(f"a{k}", serial=k), name=DRIVE_NAME, dc=True) for k in range(1, 7)]
    escs.append(Esc(Axia80(), name=AXIA_NAME, dc=False))
    return Bus(escs)


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def line(name: str, t: list[float], base: float | None = None) -> str:
    med = statistics.median(t)
    out = f"  {name:<44} median {med:8.1f} us   p99 {pct(t, 0.99):8.1f} us"
    return out + (f"   x{med / base:5.2f}" if base else "")


# ---- 1. in process --------------------------------------------------------------------------
def in_process(cycles: int) -> None:
    bus = build_bus()
    Master(bus).to_op(RX, TX)
    lrw = frame.build([(Cmd.LRW, 0, 0, IOMAP)])
    dc = frame.build([(Cmd.LRW, 0, 0, IOMAP), (Cmd.FRMW, 0x1001, 0x0910, 8)])

    def run(template: bytearray, step) -> list[float]:
        out = []
        for _ in range(cycles):
            f = bytearray(template)
            t0 = time.perf_counter_ns()
            step(f)
            out.append((time.perf_counter_ns() - t0) / 1000)
        return out

    def baseline(f: bytearray) -> None:
        frame.parse(f)
        bytes(f)

    def serve(f: bytearray) -> None:
        bus.process(f)
        bus.after_reply()

    f = bytearray(lrw)
    serve(f)
    assert frame.wkc_of(f, frame.parse(f)[0]) == 21, "the bench bus is not in OP"
    base = run(lrw, baseline)
    b = statistics.median(base)
    print(f"in process, {cycles} frames, LRW of {IOMAP} B, 7 slaves (ratio to the baseline):")
    print(line("baseline: parse + copy the frame", base))
    print(line("Bus.process + after_reply, LRW", run(lrw, serve), b))
    print(line("Bus.process + after_reply, LRW + FRMW (DC)", run(dc, serve), b))


# ---- 2. on a veth pair ----------------------------------------------------------------------
def _realtime(rt: bool) -> None:
    if rt:
        with contextlib.suppress(PermissionError, OSError):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))


def _emulator(ifname: str, stop, rt: bool, conn) -> None:
    from backends.vbus.net import Responder

    _realtime(rt)
    r = Responder(ifname, build_bus())
    conn.send("ready")
    r.serve(stop, poll_s=0.05)
    conn.send(r.stats())


def _echo(ifname: str, stop, rt: bool, conn) -> None:
    _realtime(rt)
    s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(frame.ETHERTYPE))
    s.bind((ifname, frame.ETHERTYPE))
    s.settimeout(0.05)
    buf = bytearray(1518)
    mv = memoryview(buf)
    conn.send("ready")
    while not stop.is_set():
        try:
            n = s.recv_into(buf)
        except TimeoutError:
            continue
        s.send(mv[:n])
    conn.send({})


def _start(target, ifname: str, rt: bool):
    ctx = mp.get_context("fork")
    stop = ctx.Event()
    here, there = ctx.Pipe()
    p = ctx.Process(target=target, args=(ifname, stop, rt, there), daemon=True)
    p.start()
    assert here.poll(10) and here.recv() == "ready"
    return p, stop, here


def _stop(p, stop, conn) -> dict:
    stop.set()
    stats = conn.recv() if conn.poll(5) else {}
    p.join(3)
    return stats


def _round_trips(m, cycles: int) -> tuple[list[float], int]:
    out, bad = [], 0
    for _ in range(cycles):
        t0 = time.perf_counter_ns()
        m.send_processdata()
        wkc = m.receive_processdata(2000)
        out.append((time.perf_counter_ns() - t0) / 1000)
        bad += wkc != m.expected_wkc
    return out, bad


def on_veth(cycles: int, rt: bool, dc: bool) -> None:
    import pysoem

    tag = f"{os.getpid() % 100000}"
    mif, sif = f"vmescb{tag}", f"vsescb{tag}"
    subprocess.run(["ip", "link", "add", mif, "type", "veth", "peer", "name", sif], check=True)
    try:
        for i in (mif, sif):
            subprocess.run(["ip", "link", "set", i, "up"], check=True)
        emu = _start(_emulator, sif, rt)
        m = pysoem.Master()
        m.open(mif)
        try:
            assert m.config_init() == 7
            if dc:
                m.config_dc()
            m.config_map()
            m.state_check(pysoem.SAFEOP_STATE, 50_000)
            m.send_processdata()
            m.receive_processdata(2000)
            m.state = pysoem.OP_STATE
            m.write_state()
            m.state_check(pysoem.OP_STATE, 50_000)
            _round_trips(m, 200)
            emu_t, bad = _round_trips(m, cycles)
            stats = _stop(*emu)
            echo = _start(_echo, sif, rt)
            _round_trips(m, 200)
            echo_t, _ = _round_trips(m, cycles)
            _stop(*echo)
        finally:
            m.close()
    finally:
        subprocess.run(["ip", "link", "del", mif], check=False)
    b = statistics.median(echo_t)
    print(f"veth pair, pysoem send+receive, {cycles} cycles, DC {'on' if dc else 'off'}:")
    print(line("bare echo responder (baseline)", echo_t))
    print(line(f"emulator (WKC errors: {bad})", emu_t, b))
    med, p99 = stats.get("processing_median_us", 0.0), stats.get("processing_p99_us", 0.0)
    print(
        f"  {'emulator processing (frame in -> reply sent)':<44} median {med:8.1f} us   p99 {p99:8.1f} us"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cycles", type=int, default=5000)
    ap.add_argument("--rt", action="store_true", help="SCHED_FIFO 50 for the responders")
    args = ap.parse_args()
    in_process(args.cycles)
    try:
        socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(frame.ETHERTYPE)).close()
    except PermissionError:
        print("veth part skipped: raw sockets need root or CAP_NET_RAW")
        return
    for dc in (False, True):
        on_veth(args.cycles, args.rt, dc)


if __name__ == "__main__":
    main()
