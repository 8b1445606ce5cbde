"""The bolt gripper on the EtherCAT cell (issue 11): an EL2008 output drives its valve, an
EL1008 input is its closed sensor (config/ethercat.toml [gripper]).

Without a network: a cell without a gripper refuses grip() and says what to add; the gripper's
follow check as a pure function. Over the virtual bus (root, a veth pair): bring-up with the two
terminals, grip -> the valve bit on the wire -> the emulated jaws after their travel time ->
the sensor bit -> Measurement.gripper_closed; a stuck gripper is a gripper fault; and a
fasten-mode headless demo (its open / close sequence) over the bus against the simulator's.
"""

from __future__ import annotations

import math
import time
import tomllib

import numpy as np
import pytest
from helpers import Bus, headless_demo, realtime, shared_box_config, why_no_bus

from backends.ethercat import EtherCATBackend
from backends.ethercat.config import DEFAULT_PATH, load_ethercat_config, parse_ethercat_config
from backends.ethercat.faults import gripper_cause
from controller.backend import BackendState, FaultKind
from controller.errors import BackendError

CFG = load_ethercat_config(shared_box_config())
needs_bus = pytest.mark.skipif(bool(why_no_bus()), reason=why_no_bus() or "runs")


# ---- no network ----------------------------------------------------------------------------
def test_a_cell_without_gripper_refuses_grip_and_says_what_to_add():
    d = tomllib.loads(DEFAULT_PATH.read_text())
    del d["gripper"]
    d["slaves"] = d["slaves"][:7]  # the 6 drives and the Axia80 only
    cfg = parse_ethercat_config(d)
    b = EtherCATBackend(cfg, "lo", np.ones(6))
    with pytest.raises(BackendError) as info:
        b.grip(False)
    msg = str(info.value)
    assert "the EtherCAT cell has no gripper: config/ethercat.toml has no [gripper]" in msg
    assert "role = 'digital_out'" in msg and "role = 'digital_in'" in msg
    assert "valve, valve_channel, closed_sensor, closed_sensor_channel" in msg
    assert b.img.gripper_closed  # no gripper: the bolt is taken as held


def test_grip_sets_the_valve_bit_of_its_polarity():
    b = EtherCATBackend(CFG, "lo", np.ones(6))
    assert not b.img.valve_on  # spring-closing: off = closed, from the first frame
    b.grip(False)
    assert b.img.valve_on and b.img.out[7] == bytearray([1]) and not b.gripper_commanded_closed
    b.grip(True)
    assert not b.img.valve_on and b.img.out[7] == bytearray([0])
    d = tomllib.loads(DEFAULT_PATH.read_text())
    d["gripper"].update(valve_energized="close", valve_channel=3)
    b = EtherCATBackend(parse_ethercat_config(d), "lo", np.ones(6))
    assert b.img.out[7] == bytearray([0b100])  # energized = closed, channel 3 = bit 2
    b.grip(False)
    assert b.img.out[7] == bytearray([0])


def test_gripper_cause():
    assert gripper_cause(True, True, 5.0, 0.6) == ""  # followed
    assert gripper_cause(False, True, 0.59, 0.6) == ""  # still within its travel time
    msg = gripper_cause(False, True, 0.6, 0.6)
    assert msg.startswith("gripper commanded open 0.600 s ago but its closed sensor still reads")
    assert "closed (limit follow_timeout_s = 0.6 s)" in msg
    assert "commanded closed" in gripper_cause(True, False, 1.0, 0.6)


# ---- over the virtual bus ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def bus():
    b = Bus("egrip")
    yield b
    b.down()


@pytest.fixture(scope="module")
def backend(bus):
    from pipebolt.rig import load_kinematics
    from pipebolt.settings import load_config

    kin = load_kinematics(load_config())
    b = EtherCATBackend(CFG, bus.ifname, kin.velocity_limit)
    with realtime():
        b.configure()
        b.activate()
    yield b
    b.close()


def cycles(b: EtherCATBackend, q, n: int, until=None):
    """n cycles holding q (paced ~1 kHz); stops early when until(m); returns (cycles, m)."""
    m = None
    for i in range(n):
        m = b.read()
        b.write(q)
        if until is not None and until(m):
            return i + 1, m
        time.sleep(b.dt)
    return n, m


@needs_bus
def test_bringup_with_the_io_terminals(backend):
    b = backend
    assert b.expected_wkc == 24  # 8 slaves with outputs (x 2) + 8 with inputs
    states = b.slave_states()
    assert [s.name for s in states[6:]] == ["Axia80-M20", "EL2008", "EL1008"]
    assert [(s.vendor_id, s.product_code) for s in states[7:]] == [(2, 0x07D83052), (2, 0x03F03052)]
    assert [s.state for s in states] == ["OP"] * 9
    assert [(len(s.output), len(s.input)) for s in b.img.slaves[7:]] == [(1, 0), (0, 1)]
    assert b.img.valve_at == (7, 0, 0) and b.img.sensor_at == (8, 0, 0)
    with realtime():
        _n, m = cycles(b, b.q.copy(), 20)
    assert m.ok and m.gripper_closed and math.isnan(m.gripper_force_N)  # not measured
    cfg = b.cfg
    g = cfg.gripper.model_copy(update={"holding_force_N": 200.0})
    b.cfg = cfg.model_copy(update={"gripper": g})  # a nominal force configured
    try:
        with realtime():
            _n, m = cycles(b, b.q.copy(), 5)
        assert m.gripper_closed and m.gripper_force_N == 200.0  # reported while closed
    finally:
        b.cfg = cfg


@needs_bus
def test_grip_over_the_wire(backend, bus):
    """open: valve bit on the wire in the next frame, the sensor after the jaws' open time, in
    the master's next frame; close likewise."""
    from pipebolt.settings import load_config

    travel = load_config().sim.gripper  # the emulated gripper is the simulator's
    b = backend
    with realtime():
        q = b.read().q.copy()
        b.write(q)
        for closed, travel_s in ((False, travel.open_time_s), (True, travel.close_time_s)):
            b.read()
            b.grip(closed)
            b.write(q)  # this frame carries the valve bit
            n, m = cycles(b, q, 2000, until=lambda m, c=closed: m.gripper_closed == c)
            assert m.gripper_closed == closed and m.ok, m.fault
            wire = bus.fault("stats")["gripper"]
            (c_valve, _, v), (c_sensor, _, s) = wire["changes"][-2:]
            assert (v, s) == (not closed, closed)  # spring-closing: valve on = open
            print(
                f"\ngrip({closed}): sensor after {c_sensor - c_valve} bus cycles in the "
                f"emulator, {n} at the master (travel {travel_s} s)"
            )
            assert c_sensor - c_valve == pytest.approx(travel_s / b.dt, abs=2)
            assert travel_s / b.dt <= n <= travel_s / b.dt + 5  # + the frames' latency
            g = b.bus_stats()["gripper"]  # what /status and the demo summary report
            assert g == {
                "commanded_closed": closed,
                "valve_on": not closed,
                "sensor_closed": closed,
            }
    assert b.state == BackendState.ACTIVE


@needs_bus
def test_stuck_gripper_is_a_gripper_fault(backend, bus):
    b = backend
    timeout = CFG.gripper.follow_timeout_s
    with realtime():
        q = b.read().q.copy()
        b.write(q)
        bus.fault("gripper_stuck")
        b.read()
        b.grip(False)
        b.write(q)
        n, m = cycles(b, q, 3000, until=lambda m: not m.ok)
        assert not m.ok and b.state == BackendState.FAULT
        assert m.fault_kind == FaultKind.GRIPPER
        assert "gripper commanded open" in m.fault and "still reads closed" in m.fault
        assert m.gripper_closed  # the jaws stayed closed
        print(f"\nstuck gripper: fault after {n} cycles (follow_timeout_s = {timeout} s)")
        assert timeout / b.dt <= n <= timeout / b.dt + 3
        bus.fault("clear")  # the jaws follow again: open within the follow time
        b.activate()
        n, m = cycles(b, q, 2000, until=lambda m: not m.gripper_closed)
        assert m.ok and not m.gripper_closed
        b.grip(True)
        n, m = cycles(b, q, 2000, until=lambda m: m.gripper_closed)
        assert m.ok and m.gripper_closed and b.state == BackendState.ACTIVE


@needs_bus
@pytest.mark.slow
def test_fasten_demo_over_the_bus_grips_as_on_the_simulator(tmp_path):
    """`pipebolt demo --headless --screw-mode fasten` on the simulator and over a fresh bus of
    the same seed: the same phases, re-grips and result (the gripper's opens and closes go
    over the EL2008 / EL1008 and the emulated jaws)."""
    sim = headless_demo(tmp_path / "sim", "--seed", "0", "--screw-mode", "fasten")
    with Bus("egripf", seed=0) as fresh:
        args = ["--backend", "ethercat", "--ifname", fresh.ifname, "--ethercat-config"]
        over = headless_demo(
            tmp_path / "bus",
            *args,
            str(shared_box_config()),
            "--screw-mode",
            "fasten",
            prefix=fresh.taskset,
        )
        wire = fresh.fault("stats")["gripper"]["changes"]
    names = [p["name"] for p in over["phases"]]
    print(
        f"\nfasten over the bus: {over['result']} ({over['reason']}), regrips "
        f"{over['regrips']}, phases {names}; valve/sensor changes on the wire: {wire}"
    )
    assert names == [p["name"] for p in sim["phases"]]
    assert (over["result"], over["regrips"]) == (sim["result"], sim["regrips"])
    assert over["regrips"] >= 1
    assert over["bus"]["gripper"]["sensor_closed"] == over["bus"]["gripper"]["commanded_closed"]
    valve = [c for c in wire if c[1] == "valve"]
    sensor = [c for c in wire if c[1] == "sensor"]
    opens = 2 * over["regrips"] + ("release" in names)  # open + close per re-grip; release
    assert len(valve) == len(sensor) == opens
