"""The emulator's object dictionary (backends/vbus/od.py) on the drive's and the Axia80's real
dictionaries: typed SDO access, aborts, complete-access layouts, PDO remapping. No network."""

from __future__ import annotations

import struct

import pytest

from backends.vbus.axia80 import Axia80
from backends.vbus.cia402_drive import Cia402Drive
from backends.vbus.od import PRE_OP, SAFE_OP, SdoAbort, map_word


@pytest.fixture
def drive_od():
    return Cia402Drive("a1").od


@pytest.fixture
def axia_od():
    return Axia80(counts_per_force=250_000, counts_per_torque=4_000_000).od


def abort(fn, *args) -> int:
    with pytest.raises(SdoAbort) as exc:
        fn(*args)
    return exc.value.code


def test_typed_uploads(drive_od, axia_od):
    assert drive_od.upload(0x1000, 0) == struct.pack("<I", 0x00020192)
    assert drive_od.upload(0x1008, 0) == b"RGM Joint Module"
    assert drive_od.upload(0x1018, 0) == b"\x04"  # U8 highest subindex
    assert drive_od.upload(0x1018, 1) == struct.pack("<I", 0x6A)
    assert drive_od.upload(0x1018, 2) == struct.pack("<I", 0x00524D47)
    assert drive_od.upload(0x6502, 0) == struct.pack("<I", 0x380)
    assert drive_od.upload(0x6060, 0) == b"\x00"  # I8, default 0
    assert drive_od.upload(0x605A, 0) == struct.pack("<h", 2)
    assert drive_od.upload(0x6065, 0) == struct.pack("<I", 0x00100000)
    assert drive_od.upload(0x6066, 0) == struct.pack("<H", 10)
    assert drive_od.upload(0x608F, 1) == struct.pack("<I", 2**20)
    assert drive_od.upload(0x6091, 1) + drive_od.upload(0x6091, 2) == struct.pack("<II", 101, 1)
    assert axia_od.upload(0x1000, 0) == bytes(4)
    assert axia_od.upload(0x1008, 0) == b"Axia80-M20"
    assert axia_od.upload(0x2021, 0x02) == b"SI-500-20"
    assert axia_od.upload(0x2021, 0x37) == struct.pack("<i", 250_000)
    assert axia_od.upload(0x2021, 0x38) == struct.pack("<i", 4_000_000)
    assert axia_od.upload(0x2021, 0x2F) == b"\x01"  # N
    assert axia_od.upload(0x2021, 0x30) == b"\x02"  # N-m


def test_aborts(drive_od, axia_od):
    assert abort(drive_od.upload, 0x2000, 0) == 0x06020000
    assert abort(drive_od.upload, 0x1018, 9) == 0x06090011
    assert abort(drive_od.download, 0x6041, 0, b"\x00\x00") == 0x06010002
    assert abort(drive_od.download, 0x1018, 1, bytes(4)) == 0x06010002
    assert abort(axia_od.download, 0x2021, 0x37, bytes(4)) == 0x06010002
    assert abort(drive_od.download, 0x6040, 0, b"\x06") == 0x06070010  # U16 needs 2 bytes
    assert abort(drive_od.download, 0x6060, 0, b"\x08\x00") == 0x06070010
    assert abort(drive_od.download, 0x6060, 0, b"\x01") == 0x06090030  # PP: not supported
    assert abort(drive_od.download, 0x605A, 0, struct.pack("<h", 9)) == 0x06090030
    assert abort(drive_od.upload, 0x6040, 0, True) == 0x06010000  # no CA on a VAR


def test_downloads_change_values(drive_od, axia_od):
    drive_od.download(0x6060, 0, b"\x08")
    assert drive_od[0x6060] == 8
    drive_od.download(0x605A, 0, struct.pack("<h", 6))
    drive_od.download(0x6085, 0, struct.pack("<I", 123456))
    assert (drive_od[0x605A], drive_od[0x6085]) == (6, 123456)
    axia_od.download(0x7010, 2, struct.pack("<I", 1 << 31))
    assert axia_od[0x7010, 2] == 1 << 31


def test_complete_access_layouts(drive_od):
    # vbus-emulator.md section 6: sub 0 is a U8 padded to 16 bits, then the subs packed
    assert drive_od.upload(0x1C00, 0, True) == bytes([4, 0, 1, 2, 3, 4])
    assert drive_od.upload(0x1C12, 0, True) == bytes([1, 0]) + struct.pack("<H", 0x1600)
    assert drive_od.upload(0x1C13, 0, True) == bytes([1, 0]) + struct.pack("<H", 0x1A00)
    rx = drive_od.upload(0x1600, 0, True)
    assert rx == bytes([6, 0]) + struct.pack(
        "<6I", 0x60400010, 0x607A0020, 0x60FF0020, 0x60710010, 0x60600008, 0x00000008
    )
    tx = drive_od.upload(0x1A00, 0, True)
    assert tx[:2] == bytes([8, 0]) and len(tx) == 2 + 8 * 4
    assert struct.unpack_from("<8I", tx, 2)[6:] == (0x603F0010, 0x60F40020)
    # CA from sub 1 leaves sub 0 out
    assert drive_od.upload(0x1C12, 1, True) == struct.pack("<H", 0x1600)
    ident = drive_od.upload(0x1018, 0, True)
    assert ident[:2] == bytes([4, 0]) and struct.unpack_from("<4I", ident, 2)[:3] == (
        0x6A,
        0x00524D47,
        0x00010000,
    )


def test_default_mapping_sizes_match_contract(drive_od, axia_od):
    assert (drive_od.rx_pdo_bytes(), drive_od.tx_pdo_bytes()) == (14, 20)
    assert (axia_od.rx_pdo_bytes(), axia_od.tx_pdo_bytes()) == (8, 32)
    assert axia_od.upload(0x1C12, 1) == struct.pack("<H", 0x1601)


def test_master_mapping_sequence_expedited(drive_od):
    """The writes backends/ethercat sends in its PO2SO hook, byte for byte."""
    od = drive_od
    words = [0x60400010, 0x607A0020, 0x60FF0020, 0x60710010, 0x60600008, 0x00000008]
    od.download(0x1C12, 0, b"\x00")
    assert od.rx_pdo_bytes() == 0
    od.download(0x1600, 0, b"\x00")
    for k, w in enumerate(words, start=1):
        od.download(0x1600, k, struct.pack("<I", w))
    od.download(0x1600, 0, bytes([len(words)]))
    od.download(0x1C12, 1, struct.pack("<H", 0x1600))
    od.download(0x1C12, 0, b"\x01")
    assert od.rx_pdo_bytes() == 14


def test_remap_is_honoured_by_the_process_image(drive_od):
    od = drive_od
    od.download(0x1C12, 0, b"\x00")
    # a shorter RxPDO by complete access: controlword, target position, mode, pad
    new = [map_word(0x6040, 0, 16), map_word(0x607A, 0, 32), map_word(0x6060, 0, 8)]
    od.download(0x1600, 0, bytes([3, 0]) + struct.pack("<3I", *new), True)
    od.download(0x1C12, 0, b"\x01")
    assert od.rx_pdo_bytes() == 7
    od.unpack_outputs(struct.pack("<Hib", 0x000F, -123456, 8))
    assert (od[0x6040], od[0x607A], od[0x6060]) == (0x000F, -123456, 8)
    # inputs: drop everything but the statusword
    od.download(0x1C13, 0, b"\x00")
    od.download(0x1A00, 0, b"\x00")
    od.download(0x1A00, 1, struct.pack("<I", map_word(0x6041, 0, 16)))
    od.download(0x1A00, 0, b"\x01")
    od.download(0x1C13, 0, b"\x01")
    od[0x6041] = 0x1637
    assert od.tx_pdo_bytes() == 2 and od.inputs() == b"\x37\x16"


def test_pdo_rules(drive_od):
    od = drive_od
    # entries only change while sub 0 is 0
    assert abort(od.download, 0x1600, 1, struct.pack("<I", 0x60400010)) == 0x06010003
    od.download(0x1600, 0, b"\x00")
    # not mappable: a read-only input into an RxPDO, a wrong bit length, an unknown object
    for w in (0x60410010, 0x60400020, 0x20000020):
        od.download(0x1600, 1, struct.pack("<I", w))
        assert abort(od.download, 0x1600, 0, b"\x01") == 0x06040041
    od.download(0x1600, 1, struct.pack("<I", 0x60400010))
    od.download(0x1600, 0, b"\x01")
    # assignment must name an existing PDO of the right direction
    od.download(0x1C12, 0, b"\x00")
    od.download(0x1C12, 1, struct.pack("<H", 0x1A00))
    assert abort(od.download, 0x1C12, 0, b"\x01") == 0x06090030
    od.download(0x1C12, 1, struct.pack("<H", 0x1600))
    od.download(0x1C12, 0, b"\x01")
    assert od.rx_pdo_bytes() == 2


@pytest.mark.parametrize("index, sub, data", [(0x1C12, 0, b"\x00"), (0x1600, 0, b"\x00")])
def test_pdo_writes_need_preop(drive_od, index, sub, data):
    drive_od.al_state = SAFE_OP
    assert abort(drive_od.download, index, sub, data) == 0x08000022
    assert drive_od.rx_pdo_bytes() == 14
    drive_od.al_state = PRE_OP
    drive_od.download(index, sub, data)


def test_complete_access_download_checks_length(drive_od):
    drive_od.download(0x1C12, 0, b"\x00")
    assert abort(drive_od.download, 0x1C12, 0, bytes([1, 0]), True) == 0x06070010
    too_long = bytes([1, 0]) + struct.pack("<HH", 0x1600, 0)
    assert abort(drive_od.download, 0x1C12, 0, too_long, True) == 0x06070010
    drive_od.download(0x1C12, 0, bytes([1, 0]) + struct.pack("<H", 0x1600), True)
    assert drive_od.rx_pdo_bytes() == 14
