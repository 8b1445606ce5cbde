"""SII EEPROM images, built from a small description, as SOEM reads them.

Word map (ETG.1000.6 Table 16 / SOEM ethercattype.h): 0x00-0x07 ESC configuration (0x07 CRC-8,
which SOEM does not check), 0x08/0x0A/0x0C/0x0E vendor, product, revision, serial (u32),
0x18-0x1B standard mailbox (SM0 offset/size, SM1 offset/size), 0x1C mailbox protocols,
0x3E EEPROM size, 0x3F version; categories from word 0x40: type u16, length u16 in words,
data, ending with type 0xFFFF. SOEM takes the slave name from string #1 (vbus-emulator.md
section 4) and ignores the SyncM type byte and the FMMU category.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

CAT_STRINGS = 10
CAT_GENERAL = 30
CAT_FMMU = 40
CAT_SYNCM = 41
CAT_TXPDO = 50
CAT_RXPDO = 51
CAT_END = 0xFFFF

MBX_COE = 0x0004
COE_SDO, COE_SDO_INFO, COE_PDO_ASSIGN, COE_PDO_CONFIG, COE_UPLOAD, COE_COMPLETE_ACCESS = (
    0x01,
    0x02,
    0x04,
    0x08,
    0x10,
    0x20,
)
GENERAL_FLAG_NOT_LRW = 0x02
EEPROM_BYTES = 2048  # word 0x3E = 15: (15 + 1) kbit


@dataclass(frozen=True)
class SyncManagerSpec:
    """One SyncM category entry: start address, length [B], control byte, enable, type
    (1 mailbox out, 2 mailbox in, 3 process data out, 4 process data in)."""

    start: int
    length: int
    control: int
    enable: int
    sm_type: int


@dataclass(frozen=True)
class PdoEntrySpec:
    index: int
    sub: int
    bits: int
    data_type: int = 0


@dataclass(frozen=True)
class PdoSpec:
    """A PDO for the TXPDO/RXPDO categories (only used by SOEM when CoE yields no mapping)."""

    index: int
    sm: int
    entries: tuple[PdoEntrySpec, ...]


@dataclass(frozen=True)
class MailboxSpec:
    rx_offset: int = 0x1000  # SM0, master -> slave
    rx_size: int = 128
    tx_offset: int = 0x1080  # SM1, slave -> master
    tx_size: int = 128
    protocols: int = MBX_COE


@dataclass(frozen=True)
class SiiDescription:
    vendor_id: int
    product_code: int
    revision: int
    name: str
    serial: int = 0
    mailbox: MailboxSpec | None = field(default_factory=MailboxSpec)
    coe_details: int = COE_SDO | COE_SDO_INFO | COE_COMPLETE_ACCESS  # 0x23
    sync_managers: tuple[SyncManagerSpec, ...] = ()
    tx_pdos: tuple[PdoSpec, ...] = ()
    rx_pdos: tuple[PdoSpec, ...] = ()
    not_lrw: bool = False
    ebus_current_ma: int = 0

    def __post_init__(self) -> None:
        if not 0 < len(self.name.encode()) <= 40:
            raise ValueError(f"SII name must be 1..40 bytes (SOEM keeps 40), got {self.name!r}")


def standard_sync_managers(mailbox: MailboxSpec | None) -> tuple[SyncManagerSpec, ...]:
    """SM0/SM1 mailbox (if any) and SM2 0x1100 / SM3 0x1400 process data, lengths 0: SOEM
    sizes SM2/SM3 from the CoE mapping (vbus-emulator.md section 4, layout (b))."""
    sms = []
    if mailbox is not None:
        sms.append(SyncManagerSpec(mailbox.rx_offset, mailbox.rx_size, 0x26, 1, 1))
        sms.append(SyncManagerSpec(mailbox.tx_offset, mailbox.tx_size, 0x22, 1, 2))
    else:
        sms += [SyncManagerSpec(0, 0, 0, 0, 0), SyncManagerSpec(0, 0, 0, 0, 0)]
    sms.append(SyncManagerSpec(0x1100, 0, 0x64, 1, 3))
    sms.append(SyncManagerSpec(0x1400, 0, 0x20, 1, 4))
    return tuple(sms)


def crc8(data: bytes) -> int:
    """ESC configuration-area checksum: CRC-8, polynomial x^8 + x^2 + x + 1, init 0xFF."""
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc << 1 ^ 0x07) & 0xFF if crc & 0x80 else crc << 1 & 0xFF
    return crc


def _category(cat_type: int, data: bytes) -> bytes:
    if len(data) % 2:
        data += b"\0"
    return struct.pack("<HH", cat_type, len(data) // 2) + data


def _strings(strings: list[str]) -> bytes:
    out = bytearray([len(strings)])
    for s in strings:
        b = s.encode()
        out += bytes([len(b)]) + b
    return bytes(out)


def _general(d: SiiDescription) -> bytes:
    g = bytearray(32)
    g[3] = 1  # name: string #1
    g[5] = d.coe_details if d.mailbox is not None else 0
    g[11] = GENERAL_FLAG_NOT_LRW if d.not_lrw else 0
    struct.pack_into("<h", g, 12, d.ebus_current_ma)
    return bytes(g)


def _pdos(pdos: tuple[PdoSpec, ...]) -> bytes:
    out = bytearray()
    for p in pdos:
        out += struct.pack("<HBBBBH", p.index, len(p.entries), p.sm, 0, 0, 0)
        for e in p.entries:
            out += struct.pack("<HBBBBH", e.index, e.sub, 0, e.data_type, e.bits, 0)
    return bytes(out)


def build_sii(d: SiiDescription) -> bytes:
    """The EEPROM image (EEPROM_BYTES, unused bytes 0xFF)."""
    img = bytearray(0x80)
    struct.pack_into("<H", img, 0x00, 0x0C08)  # PDI control: SPI-like, no device emulation
    img[0x0E] = crc8(bytes(img[:14]))
    struct.pack_into("<IIII", img, 0x10, d.vendor_id, d.product_code, d.revision, d.serial)
    if d.mailbox is not None:
        m = d.mailbox
        struct.pack_into(
            "<HHHHH", img, 0x30, m.rx_offset, m.rx_size, m.tx_offset, m.tx_size, m.protocols
        )
    struct.pack_into("<HH", img, 0x7C, EEPROM_BYTES * 8 // 1024 - 1, 1)
    sms = d.sync_managers or standard_sync_managers(d.mailbox)
    img += _category(CAT_STRINGS, _strings([d.name]))
    img += _category(CAT_GENERAL, _general(d))
    img += _category(CAT_FMMU, bytes([1, 2, 3, 0]))
    img += _category(
        CAT_SYNCM,
        b"".join(
            struct.pack("<HHBBBB", s.start, s.length, s.control, 0, s.enable, s.sm_type)
            for s in sms
        ),
    )
    if d.tx_pdos:
        img += _category(CAT_TXPDO, _pdos(d.tx_pdos))
    if d.rx_pdos:
        img += _category(CAT_RXPDO, _pdos(d.rx_pdos))
    img += struct.pack("<H", CAT_END)
    if len(img) > EEPROM_BYTES:
        raise ValueError(f"SII image of {len(img)} bytes exceeds the {EEPROM_BYTES}-byte EEPROM")
    return bytes(img.ljust(EEPROM_BYTES, b"\xff"))


# ---- reading back (tests, `vbus status`) ----------------------------------------------------
def word(img: bytes, address: int) -> int:
    """The u16 at word `address` (0xFFFF past the end, like an erased EEPROM)."""
    b = img[2 * address : 2 * address + 2]
    return struct.unpack("<H", b)[0] if len(b) == 2 else 0xFFFF


def categories(img: bytes) -> dict[int, bytes]:
    """Category type -> data, walked from word 0x40 as SOEM's ecx_siifind does."""
    out: dict[int, bytes] = {}
    pos = 0x80
    while pos + 4 <= len(img):
        cat_type, length = struct.unpack_from("<HH", img, pos)
        if cat_type == CAT_END:
            break
        out[cat_type] = bytes(img[pos + 4 : pos + 4 + 2 * length])
        pos += 4 + 2 * length
    return out


def strings(img: bytes) -> list[str]:
    """The strings category, index base 1 (element 0 is string #1)."""
    data = categories(img).get(CAT_STRINGS, b"\0")
    out, pos = [], 1
    for _ in range(data[0]):
        n = data[pos]
        out.append(data[pos + 1 : pos + 1 + n].decode())
        pos += 1 + n
    return out
