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

The entries and types are in od_types.py, the PDO objects, write rules and plan in od_pdo.py;
this module re-exports what the device models and tests import.
"""

from __future__ import annotations

from collections.abc import Iterable

from .od_pdo import (
    RX_ASSIGN,
    TX_ASSIGN,
    PdoPlan,
    check_pdo_write,
    compile_plan,
    is_pdo_object,
    map_word,
    pdo_assign_object,
    pdo_mapping_object,
)
from .od_types import (
    ABORT_LENGTH,
    ABORT_NO_OBJECT,
    ABORT_READ_ONLY,
    ABORT_UNSUPPORTED_ACCESS,
    ABORT_WRONG_STATE,
    OP,
    PRE_OP,
    SAFE_OP,
    Access,
    DataType,
    Entry,
    ObjectCode,
    OdObject,
    PdoDir,
    SdoAbort,
    record,
    var,
)

__all__ = [
    "OP",
    "PRE_OP",
    "RX_ASSIGN",
    "SAFE_OP",
    "TX_ASSIGN",
    "Access",
    "DataType",
    "Entry",
    "ObjectCode",
    "ObjectDictionary",
    "OdObject",
    "PdoDir",
    "PdoPlan",
    "SdoAbort",
    "communication_objects",
    "map_word",
    "record",
    "var",
]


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

    # ---- PDO assignment and mapping (od_pdo.py) --------------------------------------------
    @staticmethod
    def _is_pdo_object(index: int) -> bool:
        return is_pdo_object(index)

    def _check_pdo_write(self, o: OdObject, values: dict[int, int | str]) -> None:
        check_pdo_write(self.objects, o, values)

    def plan(self, assign: int) -> PdoPlan:
        """The compiled layout of 0x1C12 (outputs) or 0x1C13 (inputs), cached until a remap."""
        p = self._plans.get(assign)
        if p is None:
            p = self._plans[assign] = self._compile(assign)
        return p

    def _compile(self, assign: int) -> PdoPlan:
        return compile_plan(self.objects, assign, self.obj)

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
