"""The emulated EL2008 / EL1008 terminals without a network: their SII as SOEM reads it (no
mailbox, one SyncM in SM0, fixed 1-bit PDOs summed per SM), their ESC through the in-process
master (SM0 process data, OP-only outputs, the SM watchdog), and the gripper plant between them
and the simulator (valve -> jaws after the travel time -> closed sensor; gripper_stuck)."""

from __future__ import annotations

import struct

import pytest
from vbus_master import FakeClock, Master

from backends.ethercat.config import load_ethercat_config
from backends.vbus import sii
from backends.vbus.bus import Bus
from backends.vbus.digital_io import (
    BECKHOFF_VENDOR,
    EL1008_PRODUCT,
    EL2008_PRODUCT,
    DigitalInputs,
    DigitalOutputs,
)
from backends.vbus.esc import Esc


def sii_pdo_bits(img: bytes, cat: int) -> dict[int, int]:
    """Bits per sync manager as SOEM's ecx_siiPDO sums them (SM >= 8: not assigned)."""
    data = sii.categories(img)[cat]
    bits: dict[int, int] = {}
    pos = 0
    while pos < len(data):
        _index, n, sm = struct.unpack_from("<HBB", data, pos)
        pos += 8
        for _ in range(n):
            if sm < 8:
                bits[sm] = bits.get(sm, 0) + data[pos + 5]
            pos += 8
    return bits


def sync_managers(img: bytes) -> list[tuple[int, int, int, int, int]]:
    data = sii.categories(img)[sii.CAT_SYNCM]
    return [
        struct.unpack_from("<HHBxBB", data, k)  # start, length, control, enable, type
        for k in range(0, len(data), 8)
    ]


@pytest.mark.parametrize(
    ("dev", "product", "cat", "sm"),
    [
        (DigitalOutputs(), EL2008_PRODUCT, sii.CAT_RXPDO, (0x0F00, 1, 0x44, 0x09, 3)),
        (DigitalInputs(), EL1008_PRODUCT, sii.CAT_TXPDO, (0x1000, 1, 0x00, 0x01, 4)),
    ],
)
def test_sii_is_a_terminal_without_mailbox(dev, product, cat, sm):
    img = sii.build_sii(dev.sii)
    assert [sii.word(img, w) | sii.word(img, w + 1) << 16 for w in (8, 10)] == [
        BECKHOFF_VENDOR,
        product,
    ]
    assert [sii.word(img, w) for w in range(0x18, 0x1D)] == [0] * 5  # no mailbox
    assert sii.categories(img)[sii.CAT_GENERAL][5] == 0  # no CoE details
    assert sii.strings(img) == [dev.device_name]  # string #1: the name SOEM shows
    assert sync_managers(img) == [sm]  # process data in SM0, as the real terminals
    assert sii_pdo_bits(img, cat) == {0: 8}  # 8 x 1 bit in SM0: one byte
    other = sii.CAT_TXPDO if cat == sii.CAT_RXPDO else sii.CAT_RXPDO
    assert other not in sii.categories(img)
    entries = sii.categories(img)[cat]
    # channel k: PDO 0x1600/0x1A00 + k with the one entry 0x7000/0x6000 + 0x10 k : 01
    first = struct.unpack_from("<H", entries, 8)[0]
    last = struct.unpack_from("<HB", entries, 7 * 16 + 8)
    assert first in (0x7000, 0x6000) and last == (first + 0x70, 1)


def terminal_bus():
    """EL2008 at position 1, EL1008 at 2, as SOEM configures them from their SII."""
    clock = FakeClock()
    out, inp = DigitalOutputs(), DigitalInputs()
    escs = [Esc(d, name=d.device_name, dc=False, clock=clock) for d in (out, inp)]
    bus = Bus(escs, clock=clock)
    m = Master(bus)
    m.assign_stations()
    s_out, s_in = m.stations()
    for s in (s_out, s_in):
        m.request(s, 0x02)
    assert [m.al(s) for s in (s_out, s_in)] == [(2, 0), (2, 0)]  # no mailbox SM to check
    # ecx_map_sm: SM0 as the SII gives it (enable set), then the FMMUs: out at 0, in at 1
    m.fpwr(s_out, 0x0800, struct.pack("<HHBBBB", 0x0F00, 1, 0x44, 0, 0x09, 0))
    m.fpwr(s_in, 0x0800, struct.pack("<HHBBBB", 0x1000, 1, 0x00, 0, 0x01, 0))
    m.fpwr(s_out, 0x0600, struct.pack("<IHBBHBBB3x", 0, 1, 0, 7, 0x0F00, 0, 2, 1))
    m.fpwr(s_in, 0x0600, struct.pack("<IHBBHBBB3x", 1, 1, 0, 7, 0x1000, 0, 1, 1))
    return m, (s_out, s_in), out, inp, clock


def test_terminals_through_their_escs():
    m, (s_out, s_in), out, inp, clock = terminal_bus()
    for s in (s_out, s_in):
        m.request(s, 0x04)
    assert [m.al(s) for s in (s_out, s_in)] == [(4, 0), (4, 0)]
    inp.set_input(1, True)
    inp.set_input(3, True)
    data, wkc = m.lrw(0, b"\x05\x00")
    assert wkc == 1 + 2  # SAFE-OP: the inputs (+1); the outputs are written (+2) ...
    assert out.value == 0  # ... but the EL2008 drives them only in OP
    data, _ = m.lrw(0, b"\x05\x00")
    assert data[1] == 0b101  # channels 1 and 3 of the EL1008
    for s in (s_out, s_in):
        m.request(s, 0x08)
    m.lrw(0, b"\x05\x00")
    assert out.value == 0x05 and out.output(1) and not out.output(2) and out.output(3)
    m.request(s_out, 0x04)  # back to SAFE-OP: every output off
    assert out.value == 0
    m.request(s_out, 0x08)
    m.lrw(0, b"\x01\x00")
    assert out.output(1)
    clock.t += 200_000_000  # no frame for 200 ms: the SM watchdog (100 ms) trips
    m.lrw(0, b"\x01\x00")
    assert m.al(s_out) == (0x14, 0x001B) and out.value == 0  # SAFE-OP+ERROR, outputs off
    assert m.al(s_in)[0] == 8  # an input terminal has no output SM to watch


def test_wrong_sm_length_is_refused_at_safeop():
    m, (s_out, _), _, _, _ = terminal_bus()
    m.fpwr(s_out, 0x0800, struct.pack("<HHBBBB", 0x0F00, 2, 0x44, 0, 0x09, 0))
    m.request(s_out, 0x04)
    assert m.al(s_out) == (0x12, 0x001D)  # PRE-OP + ERROR, invalid output configuration


def test_channels_are_checked():
    with pytest.raises(ValueError, match=r"channels 1\.\.8"):
        DigitalInputs().set_input(9, True)
    with pytest.raises(ValueError, match=r"channels 1\.\.8"):
        DigitalOutputs().output(0)


# ---- the gripper plant (the simulator behind the terminals) --------------------------------
@pytest.fixture(scope="module")
def plant():
    from backends.vbus.plant import Plant, app_config

    return Plant(app_config(seed=0), load_ethercat_config())


def steps_until(plant, pred, limit: int = 2000) -> int:
    for k in range(1, limit + 1):
        plant.step()
        if pred():
            return k
    raise AssertionError(f"not within {limit} cycles")


def test_gripper_plant_valve_to_sensor(plant):
    g = plant.gripper
    valve, sensor = g.valve, g.sensor
    assert plant.devices[7] is valve and plant.devices[8] is sensor  # after the Axia80
    assert sensor.value & 1 and plant.sim.gripper.closed  # starts closed on the bolt
    cfg = plant.sim.cfg.gripper
    valve.set_al_state(8)
    valve.apply_outputs(bytes([1]))  # energized: open (spring-closing gripper)
    n = steps_until(plant, lambda: not sensor.value & 1)
    assert n == pytest.approx(cfg.open_time_s / plant.sim.dt, abs=2)
    assert not plant.sim.gripper.closed
    (c_valve, what_v, on), (c_sensor, what_s, closed) = list(g.changes)[-2:]
    assert (what_v, on, what_s, closed) == ("valve", True, "sensor", False)
    assert c_sensor - c_valve == n - 1  # the bus cycles of `vbus stats`
    valve.apply_outputs(bytes([0]))  # off: the spring closes it on the bolt
    n = steps_until(plant, lambda: sensor.value & 1)
    assert n == pytest.approx(cfg.close_time_s / plant.sim.dt, abs=2)
    # stuck: the jaws no longer follow the valve, the sensor never changes
    g.stuck = True
    valve.apply_outputs(bytes([1]))
    for _ in range(round(3 * cfg.open_time_s / plant.sim.dt)):
        plant.step()
    assert sensor.value & 1 and plant.sim.gripper.closed
    g.stuck = False  # cleared: it follows the valve again
    steps_until(plant, lambda: not sensor.value & 1)
    valve.apply_outputs(bytes([0]))
    steps_until(plant, lambda: sensor.value & 1)
    valve.set_al_state(4)  # out of OP: the output is off, the gripper holds
    assert valve.value == 0
