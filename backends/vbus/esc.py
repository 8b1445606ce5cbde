"""One EtherCAT slave controller (ESC): its 8 KiB register image and process RAM, the AL state
machine, the SII EEPROM interface, sync managers (mailbox handshake, repeat), FMMUs and
logical addressing, the DC clock registers and the SM watchdog (vbus-emulator.md sections 3-9).

The device behind the ESC (a drive, a sensor) implements `Device`:

    od: ObjectDictionary                 # served by SDO; rx/tx_pdo_bytes() size SM2/SM3;
                                         # the ESC keeps od.al_state current
    set_al_state(state) -> None          # after every AL state change (1, 2, 4, 8; an error
                                         # state reports its state, e.g. 4 for 0x14)
    apply_outputs(buf, offset) -> None   # once per logical cycle, after the reply went out,
                                         # in SAFE-OP and OP: buf = ESC memory, offset = SM2
    pack_inputs(buf, offset) -> None     # once per logical cycle after the physics step, and
                                         # on entering SAFE-OP: fill SM3 in place
    emergency                            # optional attribute: set to send_emergency(code,
                                         # reg, data) here
    check_al_state(new_state) -> int | None   # optional: an AL status code refuses a request

A device without a mailbox (digital_io.py) has no OD: its `od` only gives the fixed PDO sizes
and the AL state, and its `sii` attribute (a SiiDescription) is the EEPROM. Otherwise
the SII is built from the OD's identity object 0x1018 and the name given (layout (b) of
vbus-emulator.md section 4: CoE mailbox SM0 0x1000/128, SM1 0x1080/128, SM2 0x1100,
SM3 0x1400). Register accesses come from bus.py as (address, memoryview) calls; `read`
and `write` return whether the access succeeded (counts in the WKC).

This file: register/RAM access, FMMUs and logical addressing, EEPROM, DC. The register map is
esc_registers.py, the AL state machine and SM watchdog esc_al.py, the mailbox sync managers
esc_sync.py (both mixins of `Esc`).
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable
from typing import Protocol, runtime_checkable

from .coe import CoeServer
from .esc_al import AlStateMachine
from .esc_registers import (
    _FMMU,
    _RO_RANGES,
    _U16,
    _U32,
    _U64,
    DL_STATUS_LAST,
    DL_STATUS_MIDDLE,
    EEP_8BYTE,
    FEATURES_DC,
    FEATURES_NO_DC,
    HOP_DELAY_NS,
    INIT,
    MEMORY_SIZE,
    PROCESS_RAM,
    REG_AL_CONTROL,
    REG_DC_DELAY,
    REG_DC_OFFSET,
    REG_DC_PORT0,
    REG_DC_RECEIVE_TIME,
    REG_DC_SYSTEM_TIME,
    REG_DL_STATUS,
    REG_EEP_ADDRESS,
    REG_EEP_CONTROL,
    REG_EEP_DATA,
    REG_FEATURES,
    REG_FMMU,
    REG_PDI_CONTROL,
    REG_SM,
    REG_STATION,
    REG_WD_DIVIDER,
    REG_WD_PDI,
    REG_WD_SM,
    REG_WD_STATUS,
)
from .esc_sync import SyncManagers
from .mailbox import TYPE_COE, Mailbox
from .od import ObjectDictionary
from .sii import CAT_SYNCM, SiiDescription, build_sii, categories


@runtime_checkable
class Device(Protocol):
    od: ObjectDictionary

    def set_al_state(self, state: int) -> None: ...

    def apply_outputs(self, buf: bytearray, offset: int) -> None: ...

    def pack_inputs(self, buf: bytearray, offset: int) -> None: ...


def _overlaps(a: int, b: int, lo: int, hi: int) -> bool:
    return a < hi and b > lo


class Esc(SyncManagers, AlStateMachine):
    """The slave controller of one device. `clock` returns ns (DC time, watchdog)."""

    def __init__(
        self,
        device: Device,
        *,
        name: str,
        dc: bool = True,
        eeprom_8byte: bool = False,
        outputs_in_safeop: bool = True,
        sii: SiiDescription | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
    ):
        self.device = device
        self.od = device.od
        if sii is None:  # a device without CoE (an I/O terminal) describes its own SII
            sii = getattr(device, "sii", None)
        if sii is None:
            vendor, product, revision, serial = (int(self.od[0x1018, s]) for s in (1, 2, 3, 4))
            sii = SiiDescription(vendor, product, revision, name=name, serial=serial)
        self.sii_description = sii
        self.sii = bytearray(build_sii(sii))
        self._sii_sms = self._sii_sync_managers()
        # the process-data SMs by their SII type (3 outputs, 4 inputs): SM2/SM3 on a mailbox
        # slave, SM0 (outputs) or SM0 (inputs) on a simple I/O terminal without a mailbox
        self.out_sm = self._sii_sm_of_type(3, default=2)
        self.in_sm = self._sii_sm_of_type(4, default=3)
        self.name = name
        self.dc = dc
        self.eeprom_8byte = eeprom_8byte
        self.outputs_in_safeop = outputs_in_safeop
        self._clock = clock
        self.mem = bytearray(MEMORY_SIZE)
        self.mv = memoryview(self.mem)
        self.station = 0
        self.state = INIT
        self.error = False
        self.lost = False  # fault: answers nothing, still passes the frame on
        self.downstream = 0  # slaves after this one (the bus sets it)
        self.inputs_on = False  # read FMMUs serve SM3 (SAFE-OP, OP)
        self.outputs_on = False  # write FMMUs fill SM2 (OP, and SAFE-OP unless stopped)
        self.skip_cycles = 0
        self._fmmus: list[tuple[int, int, int, int, int]] = []
        self._fmmus_dirty = False
        # the output (sm2_*) and input (sm3_*) process-data SMs as of entering SAFE-OP; named
        # after SM2/SM3, the usual ones, whichever SM (out_sm / in_sm) carries them
        self.sm2_start = self.sm2_length = 0
        self.sm3_start = self.sm3_length = 0
        self.wd_armed = False
        self._wd_ns = 0
        self.wd_deadline = 0
        mbx = sii.mailbox
        self.coe = CoeServer(self.od, mbx.rx_size, mbx.tx_size) if mbx else None
        self.mailbox = Mailbox(
            {TYPE_COE: self.coe.handle} if self.coe else {}, mbx.tx_size if mbx else 0
        )
        self._mbx_w: tuple[int, int, int] | None = None  # (sm, start, end): master writes
        self._mbx_r: tuple[int, int, int] | None = None  # master reads
        self._r_full = False
        self._r_msg: bytes | None = None
        if hasattr(device, "emergency"):
            device.emergency = self.send_emergency
        self._init_registers()

    # ---- set-up ---------------------------------------------------------------------------
    def _sii_sync_managers(self) -> list[tuple[int, int]]:
        """(start, length) per SM from the SII SyncM category."""
        data = categories(bytes(self.sii)).get(CAT_SYNCM, b"")
        return [struct.unpack_from("<HH", data, k) for k in range(0, len(data) - 7, 8)]

    def _sii_sm_of_type(self, sm_type: int, default: int) -> int:
        """The first SM whose SII SyncM entry has `sm_type` (SOEM ignores that byte; the
        emulator uses it to know which SM carries the process data)."""
        data = categories(bytes(self.sii)).get(CAT_SYNCM, b"")
        for k in range(0, len(data) - 7, 8):
            if data[k + 7] == sm_type and struct.unpack_from("<H", data, k)[0]:
                return k // 8
        return default

    def _init_registers(self) -> None:
        m = self.mem
        m[0x0000] = 0x11  # ESC type (as an ET1100-class ESC)
        m[0x0001] = 0x02
        m[0x0004] = 8  # FMMUs
        m[0x0005] = 8  # sync managers
        m[0x0006] = (MEMORY_SIZE - PROCESS_RAM) // 1024
        m[0x0007] = 0x0F  # port descriptor
        self.set_dc(self.dc)
        _U16.pack_into(m, REG_DL_STATUS, DL_STATUS_LAST)
        m[REG_PDI_CONTROL : REG_PDI_CONTROL + 2] = self.sii[0:2]
        _U16.pack_into(m, REG_WD_DIVIDER, 0x09C2)  # 100 us watchdog ticks (ET1100 reset)
        _U16.pack_into(m, REG_WD_PDI, 0x03E8)
        _U16.pack_into(m, REG_WD_SM, 0x03E8)  # 1000 ticks = 100 ms
        _U16.pack_into(m, REG_WD_STATUS, 1)
        _U16.pack_into(m, REG_EEP_CONTROL, EEP_8BYTE if self.eeprom_8byte else 0)
        self._set_al_status()

    def set_dc(self, enabled: bool) -> None:
        """DC capable or not (ESC features 0x0008 bit 2): SOEM's config_dc reads it."""
        self.dc = enabled
        _U16.pack_into(self.mem, REG_FEATURES, FEATURES_DC if enabled else FEATURES_NO_DC)

    def set_ring_position(self, downstream: int) -> None:
        """Called by the bus: `downstream` slaves follow this one in the ring."""
        self.downstream = downstream
        _U16.pack_into(self.mem, REG_DL_STATUS, DL_STATUS_MIDDLE if downstream else DL_STATUS_LAST)

    # ---- register/memory access (bus.py) ---------------------------------------------------
    def read(self, ado: int, out: memoryview) -> bool:
        """Copy [ado, ado + len(out)) into out; False if the access is refused (no WKC)."""
        end = ado + len(out)
        if ado < REG_DC_RECEIVE_TIME and end > REG_DC_SYSTEM_TIME:
            _U64.pack_into(self.mem, REG_DC_SYSTEM_TIME, self.system_time())
        r = self._mbx_r
        covers_last = False
        if r is not None and ado < r[2] and end > r[1]:
            if not self._r_full:
                return False  # reading an empty read mailbox: refused
            covers_last = end >= r[2]
        if end <= MEMORY_SIZE:
            out[:] = self.mv[ado:end]
        elif ado < MEMORY_SIZE:
            out[: MEMORY_SIZE - ado] = self.mv[ado:]
        if covers_last:
            if self._r_msg is not None:
                self.mailbox.consumed(self._r_msg)
            self._r_full = False
            self._r_msg = None
            self._set_sm_status()
            self._load_read_mailbox()
        return True

    def write(self, ado: int, data: memoryview) -> bool:
        """Apply a master write; False if refused (a write to a full or the read mailbox)."""
        end = ado + len(data)
        if end > PROCESS_RAM:
            w = self._mbx_w
            if w is not None and ado < w[2] and end > w[1]:
                self._write_ram(ado, data)
                if end >= w[2]:  # the last byte makes the mailbox full: serve it at once
                    self.mailbox.receive(bytes(self.mem[w[1] : w[2]]))
                    self._load_read_mailbox()
                return True
            r = self._mbx_r
            if r is not None and ado < r[2] and end > r[1]:
                return False
        if ado < PROCESS_RAM:
            self._write_registers(ado, data[: PROCESS_RAM - ado])
        if end > PROCESS_RAM:
            self._write_ram(ado, data)
        return True

    def _write_ram(self, ado: int, data: memoryview) -> None:
        lo = max(ado, PROCESS_RAM)
        hi = min(ado + len(data), MEMORY_SIZE)
        if hi > lo:
            self.mv[lo:hi] = data[lo - ado : hi - ado]

    def _write_registers(self, ado: int, data: memoryview) -> None:
        m = self.mem
        end = ado + len(data)
        if ado >= REG_DC_PORT0 + 4 and end <= REG_DC_OFFSET:
            return  # receive times and system time only (DC's FRMW every cycle): read-only
        saved = [(a, b, bytes(m[a:b])) for a, b in _RO_RANGES if a < end and b > ado]
        old_sm = (
            bytes(m[REG_SM : REG_SM + 64]) if _overlaps(ado, end, REG_SM, REG_SM + 64) else None
        )
        self.mv[ado:end] = data
        for a, b, v in saved:
            m[a:b] = v
        if _overlaps(ado, end, REG_STATION, REG_STATION + 2):
            self.station = _U16.unpack_from(m, REG_STATION)[0]
        if old_sm is not None:
            self._sm_written(old_sm)
        if _overlaps(ado, end, REG_FMMU, REG_FMMU + 0x100):
            self._fmmus_dirty = True
        if _overlaps(ado, end, REG_WD_DIVIDER, REG_WD_DIVIDER + 2) or _overlaps(
            ado, end, REG_WD_SM, REG_WD_SM + 2
        ):
            self._wd_ns = self.watchdog_ns()
        if _overlaps(ado, end, REG_AL_CONTROL, REG_AL_CONTROL + 2):
            self._al_control(m[REG_AL_CONTROL])
        if _overlaps(ado, end, REG_EEP_CONTROL, REG_EEP_CONTROL + 2):
            self._eeprom_command()
        if _overlaps(ado, end, REG_DC_PORT0, REG_DC_PORT0 + 4):
            self._dc_latch()

    # ---- logical addressing ---------------------------------------------------------------
    def _build_fmmus(self) -> None:
        out = []
        for k in range(8):
            log, length, _sb, _eb, phys, _pb, ftype, act = _FMMU.unpack_from(
                self.mem, REG_FMMU + 16 * k
            )
            if act & 1 and length and ftype & 0x03:
                out.append((log, log + length, phys, ftype & 0x01, ftype & 0x02))
        self._fmmus = out
        self._fmmus_dirty = False

    def logical(self, cmd: int, addr: int, end: int, buf: memoryview, doff: int, now: int) -> int:
        """A logical datagram [addr, end) whose data is buf[doff:]: the WKC increment."""
        if self._fmmus_dirty:
            self._build_fmmus()
        rd = wr = False
        mv = self.mv
        for ls, le, phys, is_read, is_write in self._fmmus:
            if ls >= end or le <= addr:
                continue
            lo = ls if ls > addr else addr
            hi = le if le < end else end
            p = phys + lo - ls
            d = doff + lo - addr
            if is_read and cmd != 11 and self.inputs_on:  # not LWR
                buf[d : d + hi - lo] = mv[p : p + hi - lo]
                rd = True
            if is_write and cmd != 10 and self.outputs_on:  # not LRD
                mv[p : p + hi - lo] = buf[d : d + hi - lo]
                wr = True
        if wr:
            self.wd_deadline = now + self._wd_ns
            return (3 if rd else 2) if cmd == 12 else (2 if rd else 1)
        return 1 if rd else 0

    def exchange_outputs(self) -> None:
        """After the reply: hand SM2 to the device (SAFE-OP/OP)."""
        if self.inputs_on and self.sm2_length:
            self.device.apply_outputs(self.mem, self.sm2_start)

    def refresh_inputs(self) -> None:
        """After the physics step: the device fills SM3."""
        if self.inputs_on and self.sm3_length:
            self.device.pack_inputs(self.mem, self.sm3_start)

    def skip_logical(self, cycles: int) -> None:
        """Fault injection: ignore logical datagrams for `cycles` cycles (WKC short)."""
        self.skip_cycles = max(0, int(cycles))

    # ---- EEPROM ---------------------------------------------------------------------------
    def _eeprom_command(self) -> None:
        m = self.mem
        ctrl = _U16.unpack_from(m, REG_EEP_CONTROL)[0]
        cmd = ctrl >> 8 & 0x07
        address = 2 * _U16.unpack_from(m, REG_EEP_ADDRESS)[0]
        if cmd == 1:  # read 4 or 8 bytes
            n = 8 if self.eeprom_8byte else 4
            data = bytes(self.sii[address : address + n]).ljust(n, b"\xff")
            m[REG_EEP_DATA : REG_EEP_DATA + n] = data
        elif cmd == 2 and ctrl & 0x01 and address + 2 <= len(self.sii):  # write one word
            self.sii[address : address + 2] = m[REG_EEP_DATA : REG_EEP_DATA + 2]
        _U16.pack_into(m, REG_EEP_CONTROL, EEP_8BYTE if self.eeprom_8byte else 0)

    # ---- distributed clocks -----------------------------------------------------------------
    def local_time(self) -> int:
        return self._clock()

    def system_time(self) -> int:
        offset = _U64.unpack_from(self.mem, REG_DC_OFFSET)[0]
        delay = _U32.unpack_from(self.mem, REG_DC_DELAY)[0]
        return (self.local_time() + offset + delay) & 0xFFFFFFFFFFFFFFFF

    def _dc_latch(self) -> None:
        """A write to 0x0900 latches the receive times of this frame on each port."""
        t = self.local_time()
        m = self.mem
        _U32.pack_into(m, REG_DC_PORT0, t & 0xFFFFFFFF)
        back = t + 2 * HOP_DELAY_NS * self.downstream if self.downstream else 0
        _U32.pack_into(m, REG_DC_PORT0 + 4, back & 0xFFFFFFFF)
        _U32.pack_into(m, REG_DC_PORT0 + 8, 0)
        _U32.pack_into(m, REG_DC_PORT0 + 12, 0)
        _U64.pack_into(m, REG_DC_RECEIVE_TIME, t + 40)
