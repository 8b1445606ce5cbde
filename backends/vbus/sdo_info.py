"""The CoE SDO information service (ETG.1000.6 section 5.6.3): the object list, object
descriptions and entry descriptions, as SOEM's ecx_readODlist / ecx_readODdescription /
ecx_readOEsingle (pysoem `slave.od`) ask for them. What an integrator uses to dump a slave's
dictionary before trusting a PDO map.

Payload (after the mailbox header): CoE header u16 (service 8), opcode u8 (bit 7 = more
fragments follow), reserved u8, fragments left u16, data. A long object list goes out as
several fragments, all queued at once: SOEM reads them without asking again.
"""

from __future__ import annotations

import struct

from .od import Access, ObjectCode, ObjectDictionary, OdObject, PdoDir, SdoAbort

GET_OD_LIST_REQ, GET_OD_LIST_RES = 0x01, 0x02
GET_OD_REQ, GET_OD_RES = 0x03, 0x04
GET_OE_REQ, GET_OE_RES = 0x05, 0x06
INFO_ERROR = 0x07
MORE_FOLLOWS = 0x80

HEADER = struct.Struct("<HBBH")  # CoE header, opcode, reserved, fragments left
_COE_INFO = 8 << 12
ABORT_UNSUPPORTED = 0x06010000
ABORT_NO_OBJECT = 0x06020000
ABORT_NO_SUBINDEX = 0x06090011

# object access bits: read in PRE-OP/SAFE-OP/OP, write in PRE-OP/SAFE-OP/OP, Rx/Tx mappable
_ACCESS = {Access.RO: 0x0007, Access.RW: 0x003F, Access.RW_PREOP: 0x000F}
_MAPPABLE = {PdoDir.RX: 0x0040, PdoDir.TX: 0x0080}
_DEFSTRUCT_PDO_MAPPING = 0x0021
_DEFSTRUCT_IDENTITY = 0x0023


def _error(code: int) -> bytes:
    return HEADER.pack(_COE_INFO, INFO_ERROR, 0, 0) + struct.pack("<I", code)


def _object_type(o: OdObject) -> int:
    """The data type an object description names: the entry's type for a VAR, the element
    type for an ARRAY, a DEFSTRUCT index for the standard records."""
    if o.code == ObjectCode.VAR or o.code == ObjectCode.ARRAY:
        return int(o.subs[max(o.subs)].dtype)
    if o.index == 0x1018:
        return _DEFSTRUCT_IDENTITY
    if 0x1600 <= o.index <= 0x17FF or 0x1A00 <= o.index <= 0x1BFF:
        return _DEFSTRUCT_PDO_MAPPING
    return int(o.subs[min(s for s in o.subs if s > 0)].dtype) if len(o.subs) > 1 else 0


def handle(od: ObjectDictionary, payload: bytes, size_out: int) -> list[bytes]:
    """One SDO information request -> its response fragments (CoE payloads)."""
    if len(payload) < HEADER.size + 2:
        return [_error(ABORT_UNSUPPORTED)]
    opcode = payload[2] & 0x7F
    room = size_out - 6 - HEADER.size  # data bytes per fragment
    try:
        if opcode == GET_OD_LIST_REQ:
            return _od_list(od, struct.unpack_from("<H", payload, 6)[0], room)
        if opcode == GET_OD_REQ:
            return [_od_description(od.obj(struct.unpack_from("<H", payload, 6)[0]), room)]
        if opcode == GET_OE_REQ and len(payload) >= 10:
            index, sub, value_info = struct.unpack_from("<HBB", payload, 6)
            return [_entry_description(od.obj(index), sub, value_info, room)]
    except SdoAbort as e:
        return [_error(e.code)]
    return [_error(ABORT_UNSUPPORTED)]


def _od_list(od: ObjectDictionary, list_type: int, room: int) -> list[bytes]:
    if list_type != 0x01:  # only "all objects"
        return [_error(ABORT_UNSUPPORTED)]
    data = struct.pack("<H", list_type) + b"".join(struct.pack("<H", i) for i in sorted(od.objects))
    room -= room % 2
    chunks = [data[k : k + room] for k in range(0, len(data), room)] or [b""]
    out = []
    for k, chunk in enumerate(chunks):
        left = len(chunks) - 1 - k
        op = GET_OD_LIST_RES | (MORE_FOLLOWS if left else 0)
        out.append(HEADER.pack(_COE_INFO, op, 0, left) + chunk)
    return out


def _od_description(o: OdObject, room: int) -> bytes:
    max_sub = 0 if o.code == ObjectCode.VAR else max(o.subs)
    data = struct.pack("<HHBB", o.index, _object_type(o), max_sub, int(o.code))
    return HEADER.pack(_COE_INFO, GET_OD_RES, 0, 0) + data + o.name.encode()[: room - len(data)]


def _entry_description(o: OdObject, sub: int, value_info: int, room: int) -> bytes:
    e = o.subs.get(sub)
    if e is None:
        raise SdoAbort(ABORT_NO_SUBINDEX, f"0x{o.index:04X} has no subindex {sub}")
    access = _ACCESS[e.access] | (_MAPPABLE[e.pdo] if e.pdo is not None else 0)
    data = struct.pack("<HBBHHH", o.index, sub, value_info, int(e.dtype), e.bits, access)
    return HEADER.pack(_COE_INFO, GET_OE_RES, 0, 0) + data + e.name.encode()[: room - len(data)]
