"""The application over real SOEM frames: `pipebolt demo --headless` and `pipebolt serve` with
`--backend ethercat` on the virtual bus (`pipebolt vbus`). Root (CAP_NET_RAW + CAP_NET_ADMIN)
only. Each assembly is paced at 1 kHz in real time (about 50 s), so this file takes ~3 min.

The bus configuration is config/ethercat.toml with a longer run of lost frames allowed
(helpers.shared_box_config: this shared VM stalls the master for up to ~12 ms at times).

1. The headless demo of seed 0 over a fresh bus of seed 0 against the simulator demo of seed 0:
   the same result, summary figures within helpers.DEMO_TOLERANCE, the same output files.
2. `pipebolt serve --backend ethercat`: a run through the API to done with a controller-side
   record, sim-only start arguments refused (422), a drive fault during a run (state fault, the
   0x603F code named in the status and the run record), reset refused while the fault is still
   there, recovery after `pipebolt vbus fault clear`, and a later run in the same process (the
   arm starts where the faulted run left it) that succeeds again.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
from helpers import (
    DEMO_OUTPUTS,
    DEMO_TOLERANCE,
    NOMINAL_PHASES,
    SERVE,
    Bus,
    Served,
    api_json,
    cli,
    demo_differences,
    shared_box_config,
    sim_and_bus_demo,
    why_no_bus,
)

pytestmark = pytest.mark.skipif(bool(why_no_bus()), reason=why_no_bus() or "runs")

TOKEN = "e2e-token-0123456789"
RUN_TIMEOUT_S = 150.0  # one calibrated assembly is ~50 s of robot time, paced in real time
SIM_ONLY = ("true_mass_kg", "hole_offset_mm", "hole_tilt_deg", "cross_threaded_in_sim")


def test_headless_demo_over_the_bus_matches_the_simulator(tmp_path: Path):
    sim, bus = sim_and_bus_demo(0, tmp_path, "e2ed")
    diff = demo_differences(sim, bus)
    print(f"\nseed 0, |bus - sim|: {diff} (tolerance {DEMO_TOLERANCE})")
    assert sim["result"] == "ok", sim["reason"]
    assert bus["result"] == sim["result"], bus["reason"]
    for key, tol in DEMO_TOLERANCE.items():
        assert diff[key] <= tol, f"{key}: sim {sim[key]}, bus {bus[key]}, allowed +-{tol}"
    assert [p["name"] for p in bus["phases"]] == NOMINAL_PHASES
    for side in ("sim", "bus"):
        for name in DEMO_OUTPUTS:
            assert (tmp_path / side / name).stat().st_size > 0, f"{side}/{name}"
    assert "calibration" in bus and "mass_kg" in bus["calibration"]
    assert not any(k in bus for k in SIM_ONLY)  # the bus has no simulator ground truth
    assert "true_mass_kg" not in bus["calibration"]


# ---- pipebolt serve over the bus -----------------------------------------------------------------
def call(method: str, url: str, body: dict | None = None) -> tuple[int, dict | list]:
    return api_json(method, url, TOKEN, body)


def wait_state(api: str, done, timeout: float, seen: list[str] | None = None) -> dict:
    """Poll GET /status until done(status); the states passed through go into `seen`."""
    end = time.monotonic() + timeout
    while True:
        code, st = call("GET", f"{api}/status")
        assert code == 200, st
        if seen is not None and (not seen or seen[-1] != st["state"]):
            seen.append(st["state"])
        if done(st):
            return st
        assert time.monotonic() < end, f"after {timeout} s: {st}"
        time.sleep(0.25)


def run_to_done(api: str) -> tuple[dict, list[str]]:
    code, body = call("POST", f"{api}/start")
    assert code == 200, body
    seen: list[str] = []
    st = wait_state(
        api, lambda s: s["state"] in ("idle", "fault") and s["result"], RUN_TIMEOUT_S, seen
    )
    return st, seen


def newest_run(api: str) -> dict:
    code, runs = call("GET", f"{api}/runs")
    assert code == 200 and runs, runs
    return runs[0]


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    bus = Bus("e2ev", seed=0)
    data = tmp_path_factory.mktemp("serve-ethercat")
    config = shared_box_config(data)
    # serve (and so its controller process) off the emulator's CPU, as the demo
    backend = f"--backend ethercat --ifname {bus.ifname} --ethercat-config {config}"
    template = " ".join([*bus.taskset, SERVE, backend])
    try:
        s = Served(data, TOKEN, template=template, timeout=90.0)
    except BaseException:
        bus.down()
        raise
    yield s, bus
    s.close()
    bus.down()


def test_serve_runs_an_assembly_over_the_bus(served):
    s, _bus = served
    code, st = call("GET", f"{s.api}/status")
    assert code == 200 and st["backend"] == "ethercat" and st["state"] == "idle", st
    assert st["bus"]["expected_wkc"] == 24
    print(f"\nbring-up: {st['bus']}")
    assert st["bus"]["open_to_op_s"] + st["bus"]["enable_s"] < 5.0

    code, body = call("POST", f"{s.api}/start", {"seed": 3})
    assert code == 422, body
    assert body["detail"][0]["loc"] == ["body", "seed"], body
    assert "seed is an argument of the simulator" in body["detail"][0]["msg"], body

    st, seen = run_to_done(s.api)
    assert st["state"] == "idle" and st["result"] == "ok", st
    assert "calibrating" in seen and "running" in seen, seen
    # no slave missed its datagram; single frames lost to this box's stalls are counted only
    assert st["bus"]["wkc_errors"] == 0, st["bus"]
    print(f"run 1: states {seen}, loop {st['loop']}, bus {st['bus']}")

    run = wait_for_record(s.api, "finished")
    assert run["success"] is True and run["result"] == "ok", run
    summary = run["summary"]
    assert [p["name"] for p in summary["phases"]] == NOMINAL_PHASES
    assert 4.5 < summary["peak_force_N"] < 7.0
    assert math.isfinite(summary["search_time_s"]) and summary["turns"] > 0.9
    assert "mass_kg" in summary["calibration"]
    assert summary.get("seed") is None
    assert not any(k in summary for k in SIM_ONLY), sorted(summary)
    assert "true_mass_kg" not in summary["calibration"]


def wait_for_record(api: str, state: str, timeout: float = 20.0) -> dict:
    """The newest run once the writer thread recorded it in `state`."""
    end = time.monotonic() + timeout
    while True:
        run = newest_run(api)
        if run["state"] == state and run["summary"]:
            return run
        assert time.monotonic() < end, run
        time.sleep(0.25)


def test_drive_fault_during_a_run_then_reset_and_a_new_run(served):
    s, bus = served
    code, body = call("POST", f"{s.api}/start")
    assert code == 200, body
    wait_state(s.api, lambda st: st["state"] in ("calibrating", "running"), 10.0)
    time.sleep(2.0)  # moving through the calibration poses
    r = cli("vbus", "fault", "--name", bus.name, "drive_fault", "3", "0x2310", timeout=30)
    assert r.returncode == 0, r.stdout + r.stderr
    st = wait_state(s.api, lambda st: st["state"] == "fault", 10.0)
    cause = "drive a3 fault: 0x603F = 0x2310 continuous over-current"
    assert cause in st["fault"]["reason"], st
    run = wait_for_record(s.api, "fault")
    assert run["success"] is False, run
    assert cause in run["summary"]["calibration"]["error"], run
    print(f"\nfault: {st['fault']}; run record {run['id']}: {run['state']} {run['result']}")
    code, body = call("POST", f"{s.api}/start")
    assert code == 409 and "reset first" in body["detail"], body
    # the drive latched an over-current event; the fault reset (rising edge of bit 7) clears it
    code, body = call("POST", f"{s.api}/reset")
    assert code == 200 and body["data"]["state"] == "idle", body

    # a cause that stays until it is cleared: the sensor's calibration checksum error
    r = cli("vbus", "fault", "--name", bus.name, "sensor_status", "0x20000000", timeout=30)
    assert r.returncode == 0, r.stdout + r.stderr
    st = wait_state(s.api, lambda st: st["state"] == "fault", 10.0)
    assert "calibration checksum error" in st["fault"]["reason"], st
    code, body = call("POST", f"{s.api}/reset")
    assert code >= 400, body
    assert "still faulty after" in body["detail"], body
    assert "calibration checksum error" in body["detail"], body
    assert call("GET", f"{s.api}/status")[1]["state"] == "fault"
    r = cli("vbus", "fault", "--name", bus.name, "clear", timeout=30)
    assert r.returncode == 0, r.stdout + r.stderr
    code, body = call("POST", f"{s.api}/reset")
    assert code == 200 and body["data"]["state"] == "idle", body

    st, seen = run_to_done(s.api)  # from where the faulted run left the arm
    assert st["result"] == "ok" and st["state"] == "idle", (st, seen)
    assert wait_for_record(s.api, "finished")["success"] is True
