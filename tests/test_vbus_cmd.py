"""`pipebolt vbus up|status|fault|down` on real veth pairs (root only: skipped with the reason
otherwise), and the emulator's bus-level fault hooks seen by pysoem. Each test uses its own
pair name containing "devices" (the helper that owns this file)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from pipebolt import REPO_ROOT
from pipebolt.vbus_cmd import Pair, VbusError

needs_root = pytest.mark.skipif(
    os.geteuid() != 0,
    reason="creating veth pairs needs root (CAP_NET_ADMIN) and the emulator CAP_NET_RAW",
)


def vbus(*args: str, check: bool = False) -> subprocess.CompletedProcess:
    r = subprocess.run(
        [sys.executable, "-m", "pipebolt.cli", "vbus", *args],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    if check and r.returncode != 0:
        raise AssertionError(f"vbus {' '.join(args)} -> {r.returncode}\n{r.stdout}\n{r.stderr}")
    return r


def unique_name() -> str:
    return "devices" + uuid.uuid4().hex[:5]


@pytest.fixture
def bus_name():
    name = unique_name()
    yield name
    vbus("down", "--name", name)


def test_names_are_checked():
    with pytest.raises(VbusError, match="1-13 characters"):
        Pair("Bad-Name")
    with pytest.raises(VbusError, match="1-13 characters"):
        Pair("x" * 14)
    p = Pair("devices_ok")
    assert (p.master, p.slave) == ("devices_ok-m", "devices_ok-s")


def test_emulator_refuses_a_missing_interface():
    r = subprocess.run(
        [sys.executable, "-m", "backends.vbus", "--ifname", "devicesnope0"],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "interface 'devicesnope0' does not exist" in r.stderr


def test_up_without_root_says_what_it_needs(monkeypatch):
    from pipebolt import vbus_cmd, vbus_pair

    monkeypatch.setattr(vbus_pair.os, "geteuid", lambda: 1000)
    with pytest.raises(VbusError, match=r"needs root \(CAP_NET_ADMIN"):
        vbus_cmd.up(Pair(unique_name()), [])
    with pytest.raises(VbusError, match="needs root"):
        vbus_cmd.down(Pair(unique_name()))


@needs_root
def test_up_status_fault_down(bus_name):
    r = vbus("up", "--name", bus_name, "--seed", "2", check=True)
    last = r.stdout.strip().splitlines()[-1]
    assert last == f"interface: {bus_name}-m"
    assert Path("/sys/class/net", f"{bus_name}-m").exists()
    assert Path("/sys/class/net", f"{bus_name}-s").exists()

    st = json.loads(vbus("status", "--name", bus_name, "--json", check=True).stdout)
    assert st["pair_present"] and st["emulator_alive"]
    assert st["frames"] >= 1  # the broadcast probe of `up`
    assert st["faults_active"] == []

    again = vbus("up", "--name", bus_name)
    assert again.returncode == 1 and "already up" in again.stderr

    f = vbus("fault", "--name", bus_name, "drive_fault", "2", "0x2310", check=True)
    assert f.stdout.startswith("applied: drive 2 (a2) fault, 0x603F = 0x2310")
    st = json.loads(vbus("status", "--name", bus_name, "--json", check=True).stdout)
    assert any("0x2310" in a for a in st["faults_active"])
    bad = vbus("fault", "--name", bus_name, "drive_fault", "7", "0x2310")
    assert bad.returncode == 1 and "not a drive" in bad.stderr
    g = vbus("fault", "--name", bus_name, "gripper_stuck", check=True)
    assert g.stdout.startswith("applied: gripper stuck closed: the jaws no longer follow")
    st = json.loads(vbus("status", "--name", bus_name, "--json", check=True).stdout)
    assert "gripper stuck" in st["faults_active"]
    assert vbus("fault", "--name", bus_name, "clear", check=True).stdout.startswith("applied:")
    st = json.loads(vbus("status", "--name", bus_name, "--json", check=True).stdout)
    assert st["faults_active"] == []

    r = vbus("down", "--name", bus_name, check=True)
    assert "stopped and removed" in r.stdout
    assert not Path("/sys/class/net", f"{bus_name}-m").exists()
    assert not Path("/sys/class/net", f"{bus_name}-s").exists()
    assert "was not up" in vbus("down", "--name", bus_name, check=True).stdout
    st = json.loads(vbus("status", "--name", bus_name, "--json").stdout)
    assert not st["pair_present"] and not st["emulator_alive"]


@needs_root
def test_fault_without_a_bus_says_so():
    r = vbus("fault", "--name", unique_name(), "sensor_stall")
    assert r.returncode == 1 and "is not up" in r.stderr


@pytest.fixture(scope="module")
def op_bus():
    """A bus brought to OP by pysoem with the default mapping (the devices' defaults)."""
    if os.geteuid() != 0:
        pytest.skip("creating veth pairs needs root (CAP_NET_ADMIN) and CAP_NET_RAW")
    pysoem = pytest.importorskip("pysoem")
    name = unique_name()
    vbus("up", "--name", name, check=True)
    m = pysoem.Master()
    m.open(f"{name}-m")
    try:
        assert m.config_init() == 9  # 6 drives, the Axia80, EL2008, EL1008
        for s in m.slaves:  # this test's timing is the machine's: no SM watchdog trips
            s.set_watchdog("processdata", 0)
        m.config_map()
        assert m.state_check(pysoem.SAFEOP_STATE, 500_000) == pysoem.SAFEOP_STATE
        m.send_processdata()
        m.receive_processdata(2000)
        m.state = pysoem.OP_STATE
        m.write_state()
        for _ in range(40):
            m.send_processdata()
            m.receive_processdata(2000)
            if m.state_check(pysoem.OP_STATE, 50_000) == pysoem.OP_STATE:
                break
        assert m.expected_wkc == 24  # 8 slaves with outputs x 2 + 8 with inputs
        yield m, Pair(name)
    finally:
        m.close()
        vbus("down", "--name", name)


def exchange(m, n: int = 1) -> list[int]:
    out = []
    for _ in range(n):
        m.send_processdata()
        out.append(m.receive_processdata(10_000))
        time.sleep(0.001)
    return out


def stats(pair: Pair) -> dict:
    from backends.vbus.control import request

    return request(pair.control, "stats")


@needs_root
def test_bus_faults_seen_by_pysoem(op_bus):
    from backends.vbus.control import request

    m, pair = op_bus
    assert exchange(m, 5) == [24] * 5
    assert request(pair.control, "wkc_short", 3, 2)["ok"]
    assert exchange(m, 4) == [21, 21, 24, 24]
    assert request(pair.control, "drop_frames", 1)["ok"]
    assert exchange(m, 2) == [-1, 24]
    assert request(pair.control, "wkc_short", 3, 1000)["ok"]
    assert exchange(m, 1) == [21]
    assert request(pair.control, "clear")["ok"]
    assert exchange(m, 2) == [24, 24]
    events = stats(pair)["events"]
    assert [e["kind"] for e in events[-3:]] == ["wkc_short", "drop_frames", "wkc_short"]
    assert all(e["visible_cycle"] is not None for e in events[-3:])

    assert request(pair.control, "leave_op", 2)["ok"]
    exchange(m, 2)
    m.read_state()
    assert m.slaves[1].state == pysoem_state("SAFEOP_STATE") | pysoem_state("STATE_ERROR")
    assert m.slaves[1].al_status == 0x001B
    m.slaves[1].state = pysoem_state("SAFEOP_STATE") | pysoem_state("STATE_ACK")
    m.slaves[1].write_state()
    m.slaves[1].state = pysoem_state("OP_STATE")
    m.slaves[1].write_state()
    exchange(m, 3)
    assert m.slaves[1].state_check(pysoem_state("OP_STATE"), 50_000) == pysoem_state("OP_STATE")
    assert exchange(m, 2) == [24, 24]


def pysoem_state(name: str) -> int:
    import pysoem

    return getattr(pysoem, name)
