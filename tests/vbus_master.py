"""A tiny in-process master for the vbus unit tests: builds datagrams as SOEM does, runs them
through a Bus and returns (data, wkc, adp). Plus a small test device with a 6-byte RxPDO and
a 6-byte TxPDO, and the SOEM configuration steps (station addresses, SMs, FMMUs, AL states)."""

from __future__ import annotations

import struct

from backends.vbus import frame
from backends.vbus.bus import Bus
from backends.vbus.esc import Esc
from backends.vbus.frame import Cmd
from backends.vbus.od import (
    Access,
    DataType,
    Entry,
    ObjectDictionary,
    PdoDir,
    communication_objects,
    map_word,
    record,
    var,
)

STATION0 = 0x1001
SM_MAILBOX = struct.pack("<HHBBBBHHBBBB", 0x1000, 128, 0x26, 0, 1, 0, 0x1080, 128, 0x22, 0, 1, 0)
RX_BYTES = TX_BYTES = 6
BLOB = bytes(32 + k % 95 for k in range(300))


class TinyDevice:
    """RxPDO 0x1600 = 0x7000:01 U16, :02 U32; TxPDO 0x1A00 = 0x6000:01 U16, :02 U32."""

    def __init__(self, serial: int = 1):
        objs = communication_objects(
            device_type=0x00020192,
            name="Tiny test slave",
            hw_version="1",
            sw_version="1",
            vendor=0x6A,
            product=0x00524D47,
            revision=0x00010000,
            serial=serial,
            rx_pdos={0x1600: [map_word(0x7000, 1, 16), map_word(0x7000, 2, 32)]},
            tx_pdos={0x1A00: [map_word(0x6000, 1, 16), map_word(0x6000, 2, 32)]},
        )
        rw, d = Access.RW, DataType
        objs += [
            record(
                0x7000,
                "outputs",
                {
                    1: Entry("o1", d.U16, rw, pdo=PdoDir.RX),
                    2: Entry("o2", d.U32, rw, pdo=PdoDir.RX),
                },
            ),
            record(
                0x6000,
                "inputs",
                {1: Entry("i1", d.U16, pdo=PdoDir.TX), 2: Entry("i2", d.U32, pdo=PdoDir.TX)},
            ),
            var(0x2000, "blob", d.STRING, rw, BLOB.decode()),
            var(0x2001, "u8", d.U8, rw, 7),
            var(0x2002, "u16", d.U16, rw, 0x1234),
            var(0x2003, "read only", d.U32, Access.RO, 0x12345678),
        ]
        self.od = ObjectDictionary(objs)
        self.events: list[tuple] = []
        self.refuse: dict[int, int] = {}
        self.emergency = None
        self.samples = 0

    def set_al_state(self, state: int) -> None:
        self.events.append(("state", state))

    def apply_outputs(self, buf, offset: int) -> None:
        self.events.append(("outputs", bytes(buf[offset : offset + RX_BYTES])))

    def pack_inputs(self, buf, offset: int) -> None:
        struct.pack_into("<HI", buf, offset, 0xBEEF, self.samples)
        self.events.append(("inputs", self.samples))

    def check_al_state(self, new_state: int) -> int | None:
        return self.refuse.get(new_state)


class FakeClock:
    def __init__(self, t: int = 1_000_000_000):
        self.t = t

    def __call__(self) -> int:
        return self.t


def ring(n: int = 2, clock=None, on_cycle=None, **esc_kw) -> tuple[Bus, list[TinyDevice]]:
    devs = [TinyDevice(serial=k + 1) for k in range(n)]
    kw = {"clock": clock} if clock is not None else {}
    escs = [Esc(d, name=f"Tiny {k + 1}", **kw, **esc_kw) for k, d in enumerate(devs)]
    return Bus(escs, on_cycle=on_cycle, **kw), devs


class Master:
    def __init__(self, bus: Bus):
        self.bus = bus

    def do(self, cmd: int, adp: int, ado: int, data: bytes | int) -> tuple[bytes, int, int]:
        f = frame.build([(cmd, adp, ado, data)])
        self.bus.process(f)
        dg = frame.parse(f)[0]
        out = (frame.data_of(f, dg), frame.wkc_of(f, dg), frame.adp_of(f, dg))
        self.bus.after_reply()
        return out

    # register access by station address
    def fprd(self, station: int, ado: int, n: int) -> tuple[bytes, int]:
        data, wkc, _ = self.do(Cmd.FPRD, station, ado, n)
        return data, wkc

    def fpwr(self, station: int, ado: int, data: bytes) -> int:
        return self.do(Cmd.FPWR, station, ado, data)[1]

    def u16(self, station: int, ado: int) -> int:
        return struct.unpack("<H", self.fprd(station, ado, 2)[0])[0]

    def al(self, station: int) -> tuple[int, int]:
        """(AL status, AL status code) as SOEM reads them: FPRD 0x0130, 6 bytes."""
        data, _ = self.fprd(station, 0x0130, 6)
        return data[0], struct.unpack_from("<H", data, 4)[0]

    def request(self, station: int, state: int) -> None:
        self.fpwr(station, 0x0120, struct.pack("<H", state))

    def lrw(self, addr: int, data: bytes, cmd: int = Cmd.LRW) -> tuple[bytes, int]:
        out, wkc, _ = self.do(cmd, addr & 0xFFFF, addr >> 16, data)
        return out, wkc

    # SOEM's configuration steps
    def assign_stations(self) -> None:
        for k in range(len(self.bus.slaves)):
            self.do(Cmd.APWR, -k, 0x0010, struct.pack("<H", STATION0 + k))

    def stations(self) -> list[int]:
        return [STATION0 + k for k in range(len(self.bus.slaves))]

    def to_preop(self) -> None:
        self.assign_stations()
        for s in self.stations():
            self.fpwr(s, 0x0800, SM_MAILBOX)
            self.request(s, 0x02)

    def map_process_data(self, rx: int | list[int] = RX_BYTES, tx: int | list[int] = TX_BYTES):
        """SM2/SM3 and FMMUs as config_map: outputs packed from 0, then the inputs (sizes
        per slave, or one size for all)."""
        n = len(self.bus.slaves)
        rxs = rx if isinstance(rx, list) else [rx] * n
        txs = tx if isinstance(tx, list) else [tx] * n
        log_out, log_in = 0, sum(rxs)
        for s, r, t in zip(self.stations(), rxs, txs, strict=True):
            self.fpwr(s, 0x0810, struct.pack("<HHBBBB", 0x1100, r, 0x64, 0, 1, 0))
            self.fpwr(s, 0x0818, struct.pack("<HHBBBB", 0x1400, t, 0x20, 0, 1, 0))
            fmmu_out = struct.pack("<IHBBHBBB3x", log_out, r, 0, 7, 0x1100, 0, 2, 1)
            fmmu_in = struct.pack("<IHBBHBBB3x", log_in, t, 0, 7, 0x1400, 0, 1, 1)
            self.fpwr(s, 0x0600, fmmu_out + fmmu_in)
            log_out += r
            log_in += t

    def to_op(self, rx: int | list[int] = RX_BYTES, tx: int | list[int] = TX_BYTES) -> None:
        self.to_preop()
        self.map_process_data(rx, tx)
        for s in self.stations():
            self.request(s, 0x04)
        for s in self.stations():
            self.request(s, 0x08)
