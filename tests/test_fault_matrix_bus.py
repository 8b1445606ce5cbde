"""The fault matrix's virtual-bus rows (docs/safety.md): each fault injected on the emulated
EtherCAT bus 0.5 s into a search, through the real pysoem master and the EtherCAT backend, is
detected by the detector the row names and brought to a hold. One bus, calibrated once, for all
rows (tests/fault_matrix.BusCell); the figures are measured by bench/bench_faults.py. Needs root
(a veth pair, raw sockets)."""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path

import pytest
from fault_matrix import ROWS
from helpers import why_no_bus

from pipebolt.rig import load_kinematics
from pipebolt.settings import load_config

pytestmark = pytest.mark.skipif(bool(why_no_bus()), reason=why_no_bus() or "runs")

BUS_ROWS = [name for name, r in ROWS.items() if r.kind == "vbus"]
# what each row's reason must name: the detector of the row, not a later check (a jam, a cap)
DETECTOR = {
    "bus: sensor stale": "force sensor data stale",
    "bus: sensor error status (NaN-equivalent)": "force sensor status 0x80000004",
    "bus: sensor saturated": "sensing range exceeded",
    "bus: drive fault": "drive a3 fault: 0x603F = 0x2310",
    "bus: slave leaves OP": "slave left OP",
    "bus: lost frames": "no fresh F/T sample",  # no frames: the sensor's samples stop first
    "bus: loop stall 50 ms": "control loop stalled",
    "bus: following error": "a drive is not following",
}
# the run's result code: what the detector found failing (controller.backend.FaultKind for a
# backend fault: the sensor, a drive, the bus); a frame gap lets the F/T samples go stale first
RESULT = {
    "bus: sensor stale": "sensor_fault",
    "bus: sensor error status (NaN-equivalent)": "sensor_fault",
    "bus: sensor saturated": "sensor_fault",
    "bus: drive fault": "drive_fault",
    "bus: slave leaves OP": "bus_fault",
    "bus: lost frames": "sensor_fault",
    "bus: loop stall 50 ms": "loop_stall",
    "bus: following error": "tracking_error",
}


@pytest.fixture(scope="module")
def ctx():
    app = load_config()
    c = {"app": app, "kin": load_kinematics(app), "quick": False}
    c["tmp"] = Path(tempfile.mkdtemp(prefix="pipebolt-faults-bus-"))
    yield c
    for close in c.get("cleanup", []):
        with contextlib.suppress(Exception):
            close()


def test_every_bus_row_is_listed():
    assert set(BUS_ROWS) == set(DETECTOR) == set(RESULT), "a new bus row needs its detector here"


@pytest.mark.slow
@pytest.mark.parametrize("name", BUS_ROWS)
def test_bus_row_is_detected_and_held(ctx, name):
    fig = ROWS[name].run(ctx)
    if "never injected" in fig.note:
        # the run ended before its search (on a loaded shared box, a loop stall of the master
        # itself before the injection point): the row was not exercised; once more
        fig = ROWS[name].run(ctx)
    assert fig.detected, fig.note
    assert fig.action.startswith("hold"), fig.action
    assert DETECTOR[name].lower() in fig.reason.lower(), fig.reason
    assert fig.result == RESULT[name], (fig.result, fig.reason)
    assert fig.detection_ms is not None and fig.detection_ms < 200.0  # bus cycles of 1 ms
    assert fig.motion_mm < 1.0, fig  # the arm stays where the fault found it
