"""The EtherCAT backend over real SOEM frames: pysoem on one end of a veth pair, the virtual bus
(`pipebolt vbus`, backends/vbus) on the other. Root (CAP_NET_RAW + CAP_NET_ADMIN) only.

Scan, bring-up to OP, CiA 402 enable, every fault kind of issue 8 item 3 injected through the
emulator's control socket (quick stop in the cycle the fault shows, the cause named, recovery
after `clear`), the Axia80 bias, and the full calibrated assembly through pipebolt.rig.Rig.

The test thread runs SCHED_FIFO (as the controller's loop thread does) so that the host's load
cannot starve it past the slaves' 100 ms SM watchdog; it sleeps a little every few hundred
cycles so that the kernel's real-time throttling never stalls it.
"""

from __future__ import annotations

import json
import os
import subprocess
import time

import numpy as np
import pytest
from helpers import Bus, cli, realtime, shared_box_config, why_no_bus

from backends.ethercat import EtherCATBackend, build_backend
from backends.ethercat.config import load_ethercat_config
from controller.backend import BackendState
from controller.errors import BackendError

CFG = load_ethercat_config()

pytestmark = pytest.mark.skipif(bool(why_no_bus()), reason=why_no_bus() or "runs")


@pytest.fixture(scope="module")
def bus():
    b = Bus("mstf")
    yield b
    b.down()


@pytest.fixture(scope="module")
def app_kin():
    from pipebolt.rig import load_kinematics
    from pipebolt.settings import load_config

    app = load_config()
    return app, load_kinematics(app)


@pytest.fixture(scope="module")
def backend(bus, app_kin):
    app, kin = app_kin
    b = build_backend(app, kin, bus.ifname)
    with realtime(skip_if_denied=True):
        b.configure()
        t0 = time.perf_counter()
        b.activate()
        enable_s = time.perf_counter() - t0
    b.test_enable_s = enable_s
    yield b
    b.close()


def hold(b: EtherCATBackend, q: np.ndarray, cycles: int, until_fault: bool = False):
    """Cycles with a fixed command; returns (cycles run, last measurement)."""
    m = None
    for i in range(cycles):
        m = b.read()
        b.write(q)
        if until_fault and not m.ok:
            return i + 1, m
        if i % 200 == 199:
            time.sleep(0.005)
    return cycles, m


def test_scan_finds_the_nine_slaves(bus):
    r = cli("ethercat", "scan", "--ifname", bus.ifname, "--json", timeout=60)
    assert r.returncode == 0, r.stderr
    slaves = json.loads(r.stdout)["slaves"]
    assert [s["position"] for s in slaves] == list(range(1, 10))
    for s, c in zip(slaves, CFG.slaves, strict=True):
        assert int(s["vendor_id"], 16) == c.vendor_id
        assert int(s["product_code"], 16) == c.product_code
        assert c.revision is None or int(s["revision"], 16) == c.revision
    names = ["RGM Joint Module"] * 6 + ["Axia80-M20", "EL2008", "EL1008"]
    assert [s["name"] for s in slaves] == names
    text = cli("ethercat", "scan", "--ifname", bus.ifname, timeout=60).stdout
    assert "0x26483053" in text and "0x07D83052" in text and "9 slaves on" in text


def test_configure_reaches_op_and_activate_enables_every_drive(backend):
    b = backend
    assert b.state == BackendState.ACTIVE
    assert b.expected_wkc == 24  # 8 slaves with outputs (x 2) + 8 with inputs
    assert b.calibration is not None and b.calibration.counts_per_force > 0  # read by SDO
    print(
        f"\nbring-up: open -> OP {b.timings['open_to_op_s'] * 1e3:.0f} ms, enable "
        f"{b.test_enable_s * 1e3:.0f} ms, open -> all enabled "
        f"{(b.timings['open_to_op_s'] + b.test_enable_s) * 1e3:.0f} ms"
    )
    assert b.timings["open_to_op_s"] + b.test_enable_s < 5.0
    with realtime(skip_if_denied=True):
        states = b.slave_states()
        _n, m = hold(b, b.q.copy(), 50)
    assert [s.state for s in states] == ["OP"] * 9
    assert m.ok and m.fault == "" and b.wkc_errors == 0
    assert all(sw & 0x6F == 0x27 for sw in b.img.sw)  # operation enabled


def test_bounded_target_steps(backend):
    """A 0.5 rad jump in the command moves the joint at most velocity_limit * dt per cycle."""
    b = backend
    with realtime(skip_if_denied=True):
        q0 = b.read().q.copy()
        b.write(q0)
        target = q0.copy()
        target[0] += 0.05
        qs = []
        for _ in range(100):
            m = b.read()
            qs.append(m.q[0])
            b.write(target)
        hold(b, target, 200)
        back = hold(b, q0, 300)[1]
    step = np.diff(qs).max()
    assert 0 < step <= b._dq_max[0] * 1.05
    assert back.ok and abs(back.q[0] - q0[0]) < 2e-3


FAULTS = [
    # kind, args, the cause the Measurement names, cycles the detection may take, its kind
    ("drive_fault", [3, "0x2310"], "drive a3 fault: 0x603F = 0x2310 continuous over-current",
     1, "drive"),
    ("sensor_status", ["0x80000004"], "force sensor status 0x80000004 (any error, broken gage)",
     1, "sensor"),
    ("sensor_stall", [], "force sensor data stale: sample counter", CFG.sensor_stale_cycles,
     "sensor"),
    ("following_error", [2, 900000], "joint a2 following error", 1, "drive"),
    ("wkc_short", [4, 10], "working counter 21 < 24 for 3 cycles", CFG.wkc_error_cycles, "bus"),
    (
        "leave_op",
        [5],
        "position 5 ('RGM Joint Module'): SAFE-OP+ERROR, AL status 0x001B (Sync manager watchdog)",
        1,
        "bus",
    ),
    ("drop_frames", [5], "no process-data frame came back for 3 cycles", CFG.wkc_error_cycles,
     "bus"),
]  # fmt: skip


@pytest.mark.parametrize(
    ("kind", "args", "cause", "detect", "fault_kind"), FAULTS, ids=[f[0] for f in FAULTS]
)
def test_fault_ends_in_quick_stop_and_recovers(backend, bus, kind, args, cause, detect, fault_kind):
    b = backend
    with realtime(skip_if_denied=True):
        q0 = b.read().q.copy()
        b.write(q0)
        event = bus.fault(kind, *args)["event"]
        n, m = hold(b, q0, 400, until_fault=True)
        assert not m.ok, f"{kind}: no fault after {n} cycles"
        assert cause in m.fault
        assert m.fault_kind == fault_kind  # -> the result code drive/sensor/bus_fault
        assert b.state == BackendState.FAULT
        hold(b, q0, 5)  # the quick stop keeps going out
        ev = next(e for e in bus.fault("stats")["events"] if e["id"] == event)
        print(
            f"\n{kind}: visible in cycle {ev['visible_cycle']}, {ev['reaction']} in cycle "
            f"{ev['reaction_cycle']} ({ev['cycles_to_reaction']} cycles); cause: {m.fault}"
        )
        assert ev["reaction"] == "quick_stop"
        assert 1 <= ev["cycles_to_reaction"] <= detect
        bus.fault("clear")
        t0 = time.perf_counter()
        b.activate()
        recovery_s = time.perf_counter() - t0
        n, m = hold(b, b.q.copy(), 30)
    print(f"{kind}: recovered in {recovery_s * 1e3:.0f} ms")
    assert b.state == BackendState.ACTIVE and m.ok and m.fault == ""


def test_deactivate_then_activate(backend):
    b = backend
    with realtime(skip_if_denied=True):
        b.deactivate()
        assert b.state == BackendState.INACTIVE
        assert all(sw & 0x6F == 0x23 for sw in b.img.sw)  # switched on: operation disabled
        with pytest.raises(BackendError, match="read\\(\\) needs state active"):
            b.read()
        b.activate()
        _n, m = hold(b, b.q.copy(), 20)
    assert b.state == BackendState.ACTIVE and m.ok


def test_activate_says_what_is_still_wrong(backend, bus):
    b = backend
    with realtime(skip_if_denied=True):
        q0 = b.read().q.copy()
        b.write(q0)
        bus.fault("sensor_status", "0x20000000")
        _n, m = hold(b, q0, 50, until_fault=True)
        assert "calibration checksum error" in m.fault
        with pytest.raises(BackendError, match=r"still faulty after .* s: force sensor status"):
            b.activate()
        bus.fault("clear")
        b.activate()
        _n, m = hold(b, b.q.copy(), 20)
    assert m.ok


def test_bias_sensor_tares_the_wrench(backend):
    b = backend
    with realtime(skip_if_denied=True):
        q0 = b.read().q.copy()
        b.write(q0)
        before = b.read()
        b.write(q0)
        b.bias_sensor()
        for _ in range(200):
            m = b.read()
            b.write(q0)
            if not b.bias_busy:
                break
        _n, m = hold(b, q0, 20)
    assert not b.bias_busy and m.ok
    assert np.linalg.norm(before.wrench_raw[:3]) > 1.0  # the tool's weight before
    assert np.linalg.norm(m.wrench_raw[:3]) < 0.3  # ~0 after (noise only)


def test_full_calibrated_assembly_over_the_bus(app_kin):
    """The rig the headless demo builds (pipebolt.rig.build_rig), on the EtherCAT backend
    from the factory: calibration (with the sensor's bias command) and assembly."""
    from pipebolt import rig as rig_mod
    from pipebolt.backend_factory import make_backend

    app, kin = app_kin
    fresh = Bus("msta")  # the simulated cell as a fresh demo run starts it: arm at home
    try:
        with realtime(skip_if_denied=True):
            # the shared-machine tolerance (config/ethercat-vbus.toml): this test is about the
            # assembly; the 3-cycle detection of the committed config is tested above
            backend = make_backend(
                app, "ethercat", kin=kin, ifname=fresh.ifname, config_path=shared_box_config()
            )
            rig = rig_mod.build_rig(app, kin=kin, backend=backend)
            t0 = time.perf_counter()
            rig_mod.calibrate(rig)  # paced at 1 kHz: a realtime backend
            assert rig.cycle.fault == "", rig.cycle.fault
            rig_mod.assemble(rig)
            wall = time.perf_counter() - t0
        sm = rig.cycle.sm
        print(
            f"\nassembly over the bus: {sm.result.value}, turns {sm.metrics.get('turns'):.3f}, "
            f"search {sm.metrics.get('search_time_s'):.3f} s, peak force "
            f"{rig.peak_force:.2f} N, robot time {backend.t:.1f} s in {wall:.1f} s wall, "
            f"WKC errors {backend.wkc_errors}, frames lost {backend.frames_lost}"
        )
        assert sm.success, sm.reason
        assert backend.wkc_errors == 0
        assert 4.5 < rig.peak_force < 7.0  # the 5 N contact, not a transient
        backend.close()
    finally:
        fresh.down()


def test_no_slave_answering_on_a_silent_link(app_kin):
    """A real veth pair with nobody on the far end: SOEM's discovery times out (-1)."""
    a, z = f"mstq{os.getpid() % 100000}a", f"mstq{os.getpid() % 100000}z"
    subprocess.run(["ip", "link", "add", a, "type", "veth", "peer", "name", z], check=True)
    try:
        for n in (a, z):
            subprocess.run(["ip", "link", "set", n, "up"], check=True)
        r = cli("ethercat", "scan", "--ifname", a, timeout=60)
        assert r.returncode == 2
        assert f"no EtherCAT slave answered on {a!r}: no frame came back" in r.stderr
        app, kin = app_kin
        with pytest.raises(BackendError, match="config_init returned -1"):
            build_backend(app, kin, a).configure()
    finally:
        subprocess.run(["ip", "link", "del", a], check=False)


def test_distributed_clocks_on(app_kin):
    """dc = true: config_dc + SYNC0 on the drives, the DC time follows, process data as usual."""
    _app, kin = app_kin
    cfg = CFG.model_copy(update={"dc": True})
    dc_bus = Bus("mstd")
    try:
        b = EtherCATBackend(cfg, dc_bus.ifname, kin.velocity_limit)
        with realtime(skip_if_denied=True):
            b.configure()
            b.activate()
            t0 = b.dc_time_ns
            _n, m = hold(b, b.q.copy(), 500)
            t1 = b.dc_time_ns
        b.close()
    finally:
        dc_bus.down()
    assert m.ok and b.wkc_errors == 0
    assert t0 > 8e17  # ns since 2000-01-01: the slaves' system time, set by config_dc
    assert t1 > t0  # and it runs
