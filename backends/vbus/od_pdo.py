"""PDO mapping in a CoE object dictionary: the mapping (0x16xx/0x1Axx) and assignment
(0x1C12/0x1C13) objects, the rules a write to them must pass, and the compiled process-image
layout (`PdoPlan`) that packs SM3 and unpacks SM2 every cycle.

Only byte-aligned mappings (8/16/32 bits) are supported, which is what every real drive here
uses. The functions take the dictionary's objects (index -> OdObject).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass

from .od_types import (
    ABORT_NOT_MAPPABLE,
    ABORT_SUB0_NOT_ZERO,
    ABORT_VALUE_RANGE,
    Access,
    DataType,
    Entry,
    ObjectCode,
    OdObject,
    PdoDir,
    SdoAbort,
)

Objects = dict[int, OdObject]


def _counted_object(
    index: int,
    name: str,
    code: ObjectCode,
    count_name: str,
    item_name: str,
    dtype: DataType,
    values: list[int],
    capacity: int,
) -> OdObject:
    """sub 0 = how many of subs 1..capacity are in use (U8); every sub writable in PRE-OP."""
    subs = {0: Entry(count_name, DataType.U8, Access.RW_PREOP, len(values))}
    for s in range(1, capacity + 1):
        v = values[s - 1] if s <= len(values) else 0
        subs[s] = Entry(f"{item_name} {s}", dtype, Access.RW_PREOP, v)
    return OdObject(index, name, code, subs)


def pdo_mapping_object(index: int, name: str, entries: Iterable[int], capacity: int = 16):
    """0x16xx / 0x1Axx: sub 0 = number of mapped entries, subs 1..capacity U32
    (index<<16 | sub<<8 | bits), all writable in PRE-OP."""
    return _counted_object(
        index,
        name,
        ObjectCode.RECORD,
        "number of mapped objects",
        "mapping entry",
        DataType.U32,
        list(entries),
        capacity,
    )


def pdo_assign_object(index: int, name: str, pdos: Iterable[int], capacity: int = 4):
    """0x1C12 / 0x1C13: sub 0 = number of assigned PDOs, subs 1..capacity U16 PDO indices."""
    return _counted_object(
        index,
        name,
        ObjectCode.ARRAY,
        "number of assigned PDOs",
        "assigned PDO",
        DataType.U16,
        list(pdos),
        capacity,
    )


def map_word(index: int, sub: int, bits: int) -> int:
    return index << 16 | sub << 8 | bits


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


def is_pdo_object(index: int) -> bool:
    return index in _PDO_RANGES or 0x1600 <= index <= 0x17FF or 0x1A00 <= index <= 0x1BFF


def check_pdo_write(objects: Objects, o: OdObject, values: dict[int, int | str]) -> None:
    """Raise SdoAbort unless writing `values` to the PDO object `o` leaves a valid mapping."""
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
            if not lo <= pdo <= hi or pdo not in objects:
                raise SdoAbort(
                    ABORT_VALUE_RANGE,
                    f"0x{o.index:04X}:{s:02X} = 0x{pdo:04X} is not a PDO of this slave "
                    f"(0x{lo:04X}..0x{hi:04X})",
                )
    else:
        direction = PdoDir.RX if o.index < 0x1A00 else PdoDir.TX
        mapped_entries(objects, o.index, [int(merged[s]) for s in range(1, n + 1)], direction)


def mapped_entries(
    objects: Objects, pdo: int, words: list[int], direction: PdoDir
) -> list[Entry | int]:
    """Resolve mapping words to entries (or pad widths in bits); aborts name the word."""
    out: list[Entry | int] = []
    for w in words:
        index, sub, bits = w >> 16, (w >> 8) & 0xFF, w & 0xFF
        if index == 0:
            if bits not in _PAD_FMT:
                raise SdoAbort(ABORT_NOT_MAPPABLE, f"0x{pdo:04X}: padding of {bits} bits")
            out.append(bits)
            continue
        o = objects.get(index)
        e = o.subs.get(sub) if o is not None else None
        if e is None or e.pdo != direction or e.bits != bits:
            raise SdoAbort(
                ABORT_NOT_MAPPABLE,
                f"0x{pdo:04X}: 0x{w:08X} (0x{index:04X}:{sub:02X}, {bits} bits) cannot "
                f"be mapped into a{'n Rx' if direction == PdoDir.RX else ' Tx'}PDO",
            )
        out.append(e)
    return out


def compile_plan(objects: Objects, assign: int, obj) -> PdoPlan:
    """The layout of 0x1C12 (outputs) or 0x1C13 (inputs) as currently assigned and mapped;
    obj(index) looks an object up (raising SdoAbort if it is missing)."""
    if assign not in objects:
        return PdoPlan(struct.Struct("<"), ())
    a = objects[assign]
    direction = _PDO_RANGES[assign][2]
    fmt, entries, keys = "<", [], []
    for s in range(1, int(a.subs[0].value) + 1):
        m = obj(int(a.subs[s].value))
        words = [int(m.subs[k].value) for k in range(1, int(m.subs[0].value) + 1)]
        for w, item in zip(words, mapped_entries(objects, m.index, words, direction), strict=True):
            if isinstance(item, int):
                fmt += _PAD_FMT[item]
            else:
                fmt += item.dtype.fmt
                entries.append(item)
                keys.append((w >> 16, (w >> 8) & 0xFF))
    return PdoPlan(struct.Struct(fmt), tuple(entries), tuple(keys))
