"""The ring: every datagram of a frame passes the slaves in order (vbus-emulator.md section 2).

Auto-increment commands address the slave where ADP reaches 0 (each slave increments ADP);
configured-address commands the slave whose station address 0x0010 equals ADP; broadcasts
every slave (BRD ORs the registers into the data); logical commands every slave with an
FMMU overlapping [address, address + n). FRMW/ARMW: the addressed slave reads, the others
write what it read. After the reply of a frame that held a logical datagram has been sent,
`after_reply` runs the cycle: outputs to the devices, `on_cycle()` (the physics step), new
inputs from the devices.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from .esc import Esc
from .frame import U16, Cmd, Datagram, parse, wkc_increment

_AP = frozenset({Cmd.APRD, Cmd.APWR, Cmd.APRW, Cmd.ARMW})
_FP = frozenset({Cmd.FPRD, Cmd.FPWR, Cmd.FPRW, Cmd.FRMW})
_B = frozenset({Cmd.BRD, Cmd.BWR, Cmd.BRW})
_L = frozenset({Cmd.LRD, Cmd.LWR, Cmd.LRW})
_REG_READ = frozenset({Cmd.APRD, Cmd.FPRD})
_REG_WRITE = frozenset({Cmd.APWR, Cmd.FPWR})


class Bus:
    """The slaves in ring order (SOEM position 1 first)."""

    def __init__(
        self,
        slaves: Sequence[Esc],
        on_cycle: Callable[[], None] | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
    ):
        if not slaves:
            raise ValueError("a bus needs at least one slave")
        self.slaves = list(slaves)
        n = len(self.slaves)
        for k, s in enumerate(self.slaves):
            s.set_ring_position(n - 1 - k)
        self.on_cycle = on_cycle
        self._clock = clock
        self._cycle_pending = False
        self.frames = 0
        self.cycles = 0

    # ---- one frame ------------------------------------------------------------------------
    def process(self, frame: bytearray, nbytes: int | None = None) -> None:
        """Answer the frame in place (raises frame.FrameError if it is malformed)."""
        dgs = parse(frame, nbytes)
        now = self._clock()
        for s in self.slaves:
            if s.wd_armed and now > s.wd_deadline:
                s.poll(now)
        mv = memoryview(frame)
        for dg in dgs:
            cmd = dg.cmd
            if cmd in _L:
                wkc = self._logical(mv, dg, now)
            elif cmd in _FP:
                wkc = self._configured(mv, dg)
            elif cmd in _AP or cmd in _B:
                wkc = self._positional(mv, dg)
            else:
                continue
            if wkc:
                off = dg.wkc_offset
                U16.pack_into(mv, off, (U16.unpack_from(mv, off)[0] + wkc) & 0xFFFF)
        self.frames += 1

    def after_reply(self) -> None:
        """The cycle of a frame with logical datagrams, once its reply is on the wire."""
        if not self._cycle_pending:
            return
        self._cycle_pending = False
        self.cycles += 1
        slaves = self.slaves
        for s in slaves:  # Esc.exchange_outputs, inlined (per cycle x 7)
            if s.inputs_on and s.sm2_length:
                s.device.apply_outputs(s.mem, s.sm2_start)
        if self.on_cycle is not None:
            self.on_cycle()
        for s in slaves:  # Esc.refresh_inputs, inlined
            if s.inputs_on and s.sm3_length:
                s.device.pack_inputs(s.mem, s.sm3_start)
            if s.skip_cycles:
                s.skip_cycles -= 1

    # ---- addressing modes -----------------------------------------------------------------
    def _logical(self, mv: memoryview, dg: Datagram, now: int) -> int:
        addr = dg.logical_address
        end = addr + dg.length
        doff = dg.data_offset
        wkc = 0
        for s in self.slaves:
            if not s.lost and not s.skip_cycles:
                wkc += s.logical(dg.cmd, addr, end, mv, doff, now)
        self._cycle_pending = True
        return wkc

    def _configured(self, mv: memoryview, dg: Datagram) -> int:
        data = mv[dg.data_offset : dg.wkc_offset]
        wkc = 0
        if dg.cmd == Cmd.FRMW:
            for s in self.slaves:
                if s.lost:
                    continue
                ok = s.read(dg.ado, data) if s.station == dg.adp else s.write(dg.ado, data)
                wkc += 1 if ok else 0
            return wkc
        for s in self.slaves:  # every slave with that address answers (normally one)
            if s.station == dg.adp and not s.lost:
                wkc += _access(s, dg.cmd, dg.ado, data)
        return wkc

    def _positional(self, mv: memoryview, dg: Datagram) -> int:
        """Auto-increment and broadcast commands: ADP counts up at every slave."""
        data = mv[dg.data_offset : dg.wkc_offset]
        adp = dg.adp
        cmd = dg.cmd
        wkc = 0
        for s in self.slaves:
            if not s.lost:
                if cmd in _B:
                    wkc += _broadcast(s, cmd, dg.ado, data)
                elif adp == 0:
                    wkc += _access(s, Cmd.APRD if cmd == Cmd.ARMW else cmd, dg.ado, data)
                elif cmd == Cmd.ARMW:
                    wkc += 1 if s.write(dg.ado, data) else 0
            adp = (adp + 1) & 0xFFFF
        U16.pack_into(mv, dg.offset + 2, adp)
        return wkc


def _access(s: Esc, cmd: int, ado: int, data: memoryview) -> int:
    """One addressed slave, APxx/FPxx: read replaces the data, write stores it."""
    if cmd in _REG_READ:
        return 1 if s.read(ado, data) else 0
    if cmd in _REG_WRITE:
        return 1 if s.write(ado, data) else 0
    # read-write: the slave reads the old content into the frame and stores the new one
    old = bytearray(len(data))
    read_ok = s.read(ado, memoryview(old))
    write_ok = s.write(ado, data)
    if read_ok:
        data[:] = old
    return wkc_increment(cmd, read_ok, write_ok)


def _broadcast(s: Esc, cmd: int, ado: int, data: memoryview) -> int:
    """BRD ORs the slave's registers into the data; BWR writes; BRW does both (it stores the
    data as it arrived, before the OR)."""
    if cmd == Cmd.BWR:
        return 1 if s.write(ado, data) else 0
    incoming = bytes(data) if cmd == Cmd.BRW else b""
    n = len(data)
    mine = bytearray(n)
    read_ok = s.read(ado, memoryview(mine))
    if read_ok:
        merged = int.from_bytes(data, "little") | int.from_bytes(mine, "little")
        data[:] = merged.to_bytes(n, "little")
    write_ok = cmd == Cmd.BRW and s.write(ado, memoryview(incoming))
    return wkc_increment(cmd, read_ok, write_ok)
