"""A CoE object dictionary: typed entries, access rights, complete access, PDO mapping.

What the CoE SDO server (coe.py) calls::

    od.upload(index, sub, complete) -> bytes          # raises SdoAbort(code)
    od.download(index, sub, data, complete) -> None   # raises SdoAbort(code)
    od.rx_pdo_bytes() / od.tx_pdo_bytes() -> int      # SM2 / SM3 sizes from 0x1C12 / 0x1C13
    od.al_state = 2 | 4 | 8     # the ESC keeps it current (PDO writes need PRE-OP)

and what the device models call every cycle::

    od.unpack_outputs(buf, offset)   # SM2 image -> the mapped RxPDO entries' values
    od.pack_inputs(buf, offset)      # the mapped TxPDO entries' values -> SM3 image

The pack/unpack plan is compiled from the current assignment (0x1C12/0x1C13) and mapping
(0x16xx/0x1Axx) objects, so a remap by the master in PRE-OP is honoured. Complete-access
layouts (vbus-emulator.md section 6): sub 0 is a U8 padded to 16 bits, then subs 1..n packed.
Only byte-aligned mappings (8/16/32 bits) are supported, which is what every real drive here uses.
"""

from __future__ import annotations

import enum
import struct
from collections.abc import Callable, Iterable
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


def pdo_mapping_object(index: int, name: str, entries: Iterable[int], capacity: int = 16):
    """0x16xx / 0x1Axx: sub 0 = number of mapped entries, subs 1..capacity U32
    (index<<16 | sub<<8 | bits), all writable in PRE-OP."""
    entries = list(entries)
    subs = {0: Entry("number of mapped objects", DataType.U8, Access.RW_PREOP, len(entries))}
    for s in range(1, capacity + 1):
        v = entries[s - 1] if s <= len(entries) else 0
        subs[s] = Entry(f"mapping entry {s}", DataType.U32, Access.RW_PREOP, v)
    return OdObject(index, name, ObjectCode.RECORD, subs)


def pdo_assign_object(index: int, name: str, pdos: Iterable[int], capacity: int = 4):
    """0x1C12 / 0x1C13: sub 0 = number of assigned PDOs, subs 1..capacity U16 PDO indices."""
    pdos = list(pdos)
    subs = {0: Entry("number of assigned PDOs", DataType.U8, Access.RW_PREOP, len(pdos))}
    for s in range(1, capacity + 1):
        v = pdos[s - 1] if s <= len(pdos) else 0
        subs[s] = Entry(f"assigned PDO {s}", DataType.U16, Access.RW_PREOP, v)
    return OdObject(index, name, ObjectCode.ARRAY, subs)


RX_ASSIGN, TX_ASSIGN = 0x1C12, 0x1C13
_PDO_RANGES = {RX_ASSIGN: (0x1600, 0x17FF, PdoDir.RX), TX_ASSIGN: (0x1A00, 0x1BFF, PdoDir.TX)}
_PAD_FMT = {8: "x", 16: "2x", 32: "4x"}


@dataclass(frozen=True)
class PdoPlan:
    """The compiled process-image layout of one direction: a struct and the entries it fills."""

    struct: struct.Struct
    entries: tuple[Entry, ...]
    keys: tuple[tuple[int, int], ...] = ()  # (index, sub) of each entry

    @property
    def size(self) -> int:
        return self.struct.size

    def position(self, index: int, sub: int = 0) -> int | None:
        """Where (index, sub) sits in the unpacked values, or None if it is not mapped."""
        try:
            return self.keys.index((index, sub))
        except ValueError:
            return None


class ObjectDictionary:
    """The dictionary of one slave; see the module docstring for the API."""

    def __init__(self, objects: Iterable[OdObject]):
        self.objects: dict[int, OdObject] = {}
        for o in objects:
            self.add(o)
        self.al_state = PRE_OP
        self._plans: dict[int, PdoPlan] = {}

    def add(self, obj: OdObject) -> None:
        if obj.index in self.objects:
            raise ValueError(f"object 0x{obj.index:04X} defined twice")
        self.objects[obj.index] = obj
        self._plans = {}

    # ---- lookup ---------------------------------------------------------------------------
    def obj(self, index: int) -> OdObject:
        try:
            return self.objects[index]
        except KeyError:
            raise SdoAbort(ABORT_NO_OBJECT, f"no object 0x{index:04X}") from None

    def entry(self, index: int, sub: int = 0) -> Entry:
        return self.obj(index).sub(sub)

    def __getitem__(self, key: int | tuple[int, int]) -> int | str:
        index, sub = key if isinstance(key, tuple) else (key, 0)
        return self.entry(index, sub).value

    def __setitem__(self, key: int | tuple[int, int], value: int | str) -> None:
        """Device-side write (no access check): the slave's own firmware updating a value."""
        index, sub = key if isinstance(key, tuple) else (key, 0)
        self.entry(index, sub).value = value

    # ---- SDO ------------------------------------------------------------------------------
    def upload(self, index: int, sub: int, complete: bool = False) -> bytes:
        o = self.obj(index)
        if not complete:
            return o.sub(sub).encode()
        if o.code == ObjectCode.VAR or sub > 1:
            raise SdoAbort(ABORT_UNSUPPORTED_ACCESS, f"0x{index:04X}: no complete access")
        out = bytearray()
        for e in o.complete_subs(sub):
            out += e.encode_fixed() if e is not o.subs[0] else bytes([int(e.value), 0])
        return bytes(out)

    def download(self, index: int, sub: int, data: bytes, complete: bool = False) -> None:
        o = self.obj(index)
        if not complete:
            e = o.sub(sub)
            self._check_writable(o, sub, e)
            value = e.decode(bytes(data))
            self._apply(o, {sub: value})
            return
        if o.code == ObjectCode.VAR or sub > 1:
            raise SdoAbort(ABORT_UNSUPPORTED_ACCESS, f"0x{index:04X}: no complete access")
        self._apply(o, self._decode_complete(o, sub, bytes(data)))

    def _decode_complete(self, o: OdObject, first: int, data: bytes) -> dict[int, int | str]:
        values: dict[int, int | str] = {}
        pos = 0
        if first == 0:
            if len(data) < 2:
                raise SdoAbort(ABORT_LENGTH, f"0x{o.index:04X}: complete access needs sub 0")
            e0 = o.subs[0]
            self._check_writable(o, 0, e0)
            values[0] = e0.decode(data[:1])
            pos = 2
        n = int(values.get(0, o.subs[0].value))
        for s in sorted(o.subs):
            if s < 1 or s > n:
                continue
            e = o.subs[s]
            chunk = data[pos : pos + e.size]
            if len(chunk) != e.size:
                raise SdoAbort(ABORT_LENGTH, f"0x{o.index:04X}: data too short for sub {s}")
            self._check_writable(o, s, e)
            values[s] = e.decode(chunk)
            pos += e.size
        if pos != len(data):
            raise SdoAbort(ABORT_LENGTH, f"0x{o.index:04X}: {len(data) - pos} bytes too many")
        return values

    def _check_writable(self, o: OdObject, sub: int, e: Entry) -> None:
        if e.access == Access.RO:
            raise SdoAbort(ABORT_READ_ONLY, f"0x{o.index:04X}:{sub:02X} is read-only")
        if e.access == Access.RW_PREOP and self.al_state != PRE_OP:
            raise SdoAbort(
                ABORT_WRONG_STATE, f"0x{o.index:04X}:{sub:02X} is writable in PRE-OP only"
            )

    def _apply(self, o: OdObject, values: dict[int, int | str]) -> None:
        """Write `values` to `o` at once, after the PDO rules have accepted the result."""
        if self._is_pdo_object(o.index):
            self._check_pdo_write(o, values)
        for s, v in values.items():
            o.subs[s].value = v
        if self._is_pdo_object(o.index):
            self._plans = {}

    # ---- PDO assignment and mapping -------------------------------------------------------
    @staticmethod
    def _is_pdo_object(index: int) -> bool:
        return index in _PDO_RANGES or 0x1600 <= index <= 0x17FF or 0x1A00 <= index <= 0x1BFF

    def _check_pdo_write(self, o: OdObject, values: dict[int, int | str]) -> None:
        n_old = int(o.subs[0].value)
        if 0 not in values and n_old != 0:
            raise SdoAbort(
                ABORT_SUB0_NOT_ZERO,
                f"0x{o.index:04X}: write sub 0 = 0 before changing its entries",
            )
        merged = {s: e.value for s, e in o.subs.items()} | values
        n = int(merged[0])
        if n > max(o.subs):
            raise SdoAbort(ABORT_VALUE_RANGE, f"0x{o.index:04X}: at most {max(o.subs)} entries")
        if o.index in _PDO_RANGES:
            lo, hi, _ = _PDO_RANGES[o.index]
            for s in range(1, n + 1):
                pdo = int(merged[s])
                if not lo <= pdo <= hi or pdo not in self.objects:
                    raise SdoAbort(
                        ABORT_VALUE_RANGE,
                        f"0x{o.index:04X}:{s:02X} = 0x{pdo:04X} is not a PDO of this slave "
                        f"(0x{lo:04X}..0x{hi:04X})",
                    )
        else:
            direction = PdoDir.RX if o.index < 0x1A00 else PdoDir.TX
            self._mapped_entries(o.index, [int(merged[s]) for s in range(1, n + 1)], direction)

    def _mapped_entries(self, pdo: int, words: list[int], direction: PdoDir) -> list[Entry | int]:
        """Resolve mapping words to entries (or pad widths in bits); aborts name the word."""
        out: list[Entry | int] = []
        for w in words:
            index, sub, bits = w >> 16, (w >> 8) & 0xFF, w & 0xFF
            if index == 0:
                if bits not in _PAD_FMT:
                    raise SdoAbort(ABORT_NOT_MAPPABLE, f"0x{pdo:04X}: padding of {bits} bits")
                out.append(bits)
                continue
            o = self.objects.get(index)
            e = o.subs.get(sub) if o is not None else None
            if e is None or e.pdo != direction or e.bits != bits:
                raise SdoAbort(
                    ABORT_NOT_MAPPABLE,
                    f"0x{pdo:04X}: 0x{w:08X} (0x{index:04X}:{sub:02X}, {bits} bits) cannot "
                    f"be mapped into a{'n Rx' if direction == PdoDir.RX else ' Tx'}PDO",
                )
            out.append(e)
        return out

    def plan(self, assign: int) -> PdoPlan:
        """The compiled layout of 0x1C12 (outputs) or 0x1C13 (inputs), cached until a remap."""
        p = self._plans.get(assign)
        if p is None:
            p = self._plans[assign] = self._compile(assign)
        return p

    def _compile(self, assign: int) -> PdoPlan:
        if assign not in self.objects:
            return PdoPlan(struct.Struct("<"), ())
        a = self.objects[assign]
        direction = _PDO_RANGES[assign][2]
        fmt, entries, keys = "<", [], []
        for s in range(1, int(a.subs[0].value) + 1):
            m = self.obj(int(a.subs[s].value))
            words = [int(m.subs[k].value) for k in range(1, int(m.subs[0].value) + 1)]
            for w, item in zip(words, self._mapped_entries(m.index, words, direction), strict=True):
                if isinstance(item, int):
                    fmt += _PAD_FMT[item]
                else:
                    fmt += item.dtype.fmt
                    entries.append(item)
                    keys.append((w >> 16, (w >> 8) & 0xFF))
        return PdoPlan(struct.Struct(fmt), tuple(entries), tuple(keys))

    def rx_pdo_bytes(self) -> int:
        return self.plan(RX_ASSIGN).size

    def tx_pdo_bytes(self) -> int:
        return self.plan(TX_ASSIGN).size

    def unpack_outputs(self, buf, offset: int = 0, apply: bool = True) -> tuple:
        """SM2 bytes -> the values of the mapped RxPDO entries (written to them if `apply`);
        returns the values in plan order (see PdoPlan.position)."""
        p = self.plan(RX_ASSIGN)
        values = p.struct.unpack_from(buf, offset)
        if apply:
            for e, v in zip(p.entries, values, strict=True):
                e.value = v
        return values

    def pack_inputs(self, buf, offset: int = 0) -> None:
        """The mapped TxPDO entries' values -> SM3 bytes."""
        p = self.plan(TX_ASSIGN)
        p.struct.pack_into(buf, offset, *[e.value for e in p.entries])

    def inputs(self) -> bytes:
        buf = bytearray(self.tx_pdo_bytes())
        self.pack_inputs(buf)
        return bytes(buf)


# ---- objects every slave here has -----------------------------------------------------------
def communication_objects(
    *,
    device_type: int,
    name: str,
    hw_version: str,
    sw_version: str,
    vendor: int,
    product: int,
    revision: int,
    serial: int,
    rx_pdos: dict[int, list[int]],
    tx_pdos: dict[int, list[int]],
) -> list[OdObject]:
    """0x1000, 0x1008-0x100A, 0x1018, 0x1C00, the PDO mapping objects and their assignment
    (each direction assigned all the given PDOs, in order)."""
    objs = [
        var(0x1000, "device type", DataType.U32, value=device_type),
        var(0x1008, "device name", DataType.STRING, value=name),
        var(0x1009, "hardware version", DataType.STRING, value=hw_version),
        var(0x100A, "software version", DataType.STRING, value=sw_version),
        record(
            0x1018,
            "identity",
            {
                1: Entry("vendor id", DataType.U32, value=vendor),
                2: Entry("product code", DataType.U32, value=product),
                3: Entry("revision", DataType.U32, value=revision),
                4: Entry("serial number", DataType.U32, value=serial),
            },
        ),
        record(
            0x1C00,
            "sync manager communication type",
            {s: Entry(f"SM{s - 1}", DataType.U8, value=s) for s in range(1, 5)},
            code=ObjectCode.ARRAY,
        ),
    ]
    for index, words in rx_pdos.items():
        objs.append(pdo_mapping_object(index, f"RxPDO 0x{index:04X}", words))
    for index, words in tx_pdos.items():
        objs.append(pdo_mapping_object(index, f"TxPDO 0x{index:04X}", words))
    objs.append(pdo_assign_object(RX_ASSIGN, "RxPDO assign", rx_pdos))
    objs.append(pdo_assign_object(TX_ASSIGN, "TxPDO assign", tx_pdos))
    return objs


def map_word(index: int, sub: int, bits: int) -> int:
    return index << 16 | sub << 8 | bits
