"""The typed entries of a CoE object dictionary: abort codes, data types and their ranges,
access rights, entries (encode/decode/validate), objects (VAR, ARRAY, RECORD) and their
builders `var` and `record` (ETG.1000.6 sections 5.6, Tables 41 and 64)."""

from __future__ import annotations

import enum
import struct
from collections.abc import Callable
from dataclasses import dataclass, field

# ---- abort codes (ETG.1000.6 Table 41, SOES esc.h) -----------------------------------------
ABORT_TOGGLE = 0x05030000
ABORT_UNKNOWN_COMMAND = 0x05040001
ABORT_UNSUPPORTED_ACCESS = 0x06010000
ABORT_WRITE_ONLY = 0x06010001
ABORT_READ_ONLY = 0x06010002
ABORT_SUB0_NOT_ZERO = 0x06010003  # "subindex cannot be written, SI0 must be 0 for write access"
ABORT_NO_OBJECT = 0x06020000
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_TOO_LONG = 0x06040042
ABORT_LENGTH = 0x06070010
ABORT_NO_SUBINDEX = 0x06090011
ABORT_VALUE_RANGE = 0x06090030
ABORT_GENERAL = 0x08000000
ABORT_WRONG_STATE = 0x08000022

PRE_OP = 2
SAFE_OP = 4
OP = 8


class SdoAbort(Exception):  # noqa: N818 (the name the contract gives)
    """An SDO request the slave refuses; `code` is the CoE abort code sent back."""

    def __init__(self, code: int, message: str = ""):
        super().__init__(f"SDO abort 0x{code:08X}" + (f": {message}" if message else ""))
        self.code = code


class DataType(enum.IntEnum):
    """CoE data type codes (ETG.1000.6 Table 64) with their struct format."""

    BOOL = 0x0001
    I8 = 0x0002
    I16 = 0x0003
    I32 = 0x0004
    U8 = 0x0005
    U16 = 0x0006
    U32 = 0x0007
    STRING = 0x0009  # VISIBLE_STRING

    @property
    def fmt(self) -> str:
        return _FMT[self]


_FMT = {
    DataType.BOOL: "B",
    DataType.I8: "b",
    DataType.I16: "h",
    DataType.I32: "i",
    DataType.U8: "B",
    DataType.U16: "H",
    DataType.U32: "I",
}
_RANGE = {
    DataType.BOOL: (0, 1),
    DataType.I8: (-(1 << 7), (1 << 7) - 1),
    DataType.I16: (-(1 << 15), (1 << 15) - 1),
    DataType.I32: (-(1 << 31), (1 << 31) - 1),
    DataType.U8: (0, (1 << 8) - 1),
    DataType.U16: (0, (1 << 16) - 1),
    DataType.U32: (0, (1 << 32) - 1),
}


class Access(enum.Enum):
    RO = "ro"
    RW = "rw"
    RW_PREOP = "rw_preop"  # writable in PRE-OP only (PDO assignment and mapping)


class ObjectCode(enum.IntEnum):
    VAR = 7
    ARRAY = 8
    RECORD = 9


class PdoDir(enum.Enum):
    RX = "rx"  # master -> slave (outputs, SM2)
    TX = "tx"  # slave -> master (inputs, SM3)


@dataclass
class Entry:
    """One subindex. `value` is an int for numeric types, a str for STRING (padded with NULs
    to `size` bytes on complete access; a plain upload returns the string's own bytes)."""

    name: str
    dtype: DataType
    access: Access = Access.RO
    value: int | str = 0
    size: int = 0  # bytes; derived for numeric types, the fixed capacity for STRING
    pdo: PdoDir | None = None  # mappable into a PDO of this direction
    check: Callable[[int], str | None] | None = None  # returns why a value is refused

    def __post_init__(self) -> None:
        if self.dtype == DataType.STRING:
            self.size = max(self.size, len(str(self.value).encode()))
        else:
            self.size = struct.calcsize(self.dtype.fmt)

    @property
    def bits(self) -> int:
        return 8 * self.size

    def encode(self) -> bytes:
        if self.dtype == DataType.STRING:
            return str(self.value).encode()
        return struct.pack("<" + self.dtype.fmt, self.value)

    def encode_fixed(self) -> bytes:
        """The entry's bytes at its full size (the complete-access layout)."""
        return self.encode().ljust(self.size, b"\0")

    def decode(self, data: bytes) -> int | str:
        """The value `data` would write; raises SdoAbort on a wrong length or value."""
        if self.dtype == DataType.STRING:
            if len(data) > self.size:
                raise SdoAbort(ABORT_LENGTH, f"{self.name}: at most {self.size} bytes")
            return data.rstrip(b"\0").decode(errors="replace")
        if len(data) != self.size:
            raise SdoAbort(ABORT_LENGTH, f"{self.name}: {self.size} bytes, got {len(data)}")
        (v,) = struct.unpack("<" + self.dtype.fmt, data)
        self._validate(v)
        return v

    def _validate(self, v: int) -> None:
        lo, hi = _RANGE[self.dtype]
        if not lo <= v <= hi:
            raise SdoAbort(ABORT_VALUE_RANGE, f"{self.name}: {v} outside {lo}..{hi}")
        if self.check is not None and (why := self.check(v)) is not None:
            raise SdoAbort(ABORT_VALUE_RANGE, f"{self.name}: {why}")


@dataclass
class OdObject:
    """One index: a VAR (sub 0 only) or an ARRAY/RECORD (sub 0 = highest subindex, U8)."""

    index: int
    name: str
    code: ObjectCode
    subs: dict[int, Entry] = field(default_factory=dict)

    def sub(self, sub: int) -> Entry:
        try:
            return self.subs[sub]
        except KeyError:
            raise SdoAbort(ABORT_NO_SUBINDEX, f"0x{self.index:04X} has no subindex {sub}") from None

    def complete_subs(self, first: int) -> list[Entry]:
        """The entries a complete access starting at `first` (0 or 1) covers: sub 0 (if
        first is 0) and subs 1..n, n = sub 0's current value."""
        n = int(self.subs[0].value)
        return [e for s, e in sorted(self.subs.items()) if first <= s <= n]


def var(index: int, name: str, dtype: DataType, access=Access.RO, value=0, **kw) -> OdObject:
    return OdObject(index, name, ObjectCode.VAR, {0: Entry(name, dtype, access, value, **kw)})


def record(index: int, name: str, entries: dict[int, Entry], code=ObjectCode.RECORD) -> OdObject:
    """A RECORD/ARRAY with a read-only sub 0 = the highest subindex."""
    subs = {0: Entry("highest subindex", DataType.U8, Access.RO, max(entries))}
    subs.update(entries)
    return OdObject(index, name, code, subs)
