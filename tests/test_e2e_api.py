"""End to end: `pipebolt serve` as a subprocess (controller process + server), driven only
through the REST API: a full simulated assembly, gains, stop during a run, and a controller
that dies (503 with the reason, /runs still answers)."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import httpx
import pytest
from helpers import Served

pytestmark = pytest.mark.slow

TOKEN = "e2e-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


class Console(Served):
    """helpers.Served with an HTTP client on the API (no token unless a call adds AUTH; reads
    need one too)."""

    def __init__(self, data_dir: Path):
        super().__init__(data_dir, TOKEN)
        self.http = httpx.Client(base_url=self.api, timeout=10.0)

    def status(self) -> dict:
        r = self.http.get("/status", headers=AUTH)
        assert r.status_code == 200, r.text
        return r.json()

    def wait_state(self, states: set[str], timeout: float) -> dict:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            s = self.status()
            if s["state"] in states:
                return s
            time.sleep(0.1)
        raise AssertionError(f"state {s['state']} (phase {s['phase']}) after {timeout} s")

    def close(self) -> None:
        self.http.close()
        super().close()


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """One `pipebolt serve` for the tests that leave it idle (it takes ~15 s to start)."""
    s = Console(tmp_path_factory.mktemp("serve"))
    try:
        yield s
    finally:
        s.close()


@pytest.fixture
def served_alone(tmp_path):
    """A `pipebolt serve` of the test's own (its controller gets killed)."""
    s = Console(tmp_path)
    try:
        yield s
    finally:
        s.close()


def _wait_run_recorded(served: Console, run_id: int, timeout: float = 10.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        run = served.http.get(f"/runs/{run_id}", headers=AUTH).json()
        if run.get("state") not in (None, "running") and run["has_telemetry"]:
            return run
        time.sleep(0.2)
    raise AssertionError(f"run {run_id} not recorded: {run}")


def test_full_assembly_through_the_api(served: Console) -> None:
    http = served.http
    assert http.post("/start").status_code == 401
    assert http.get("/status").status_code == 401  # reads need a viewer token
    assert served.status()["state"] == "idle"
    damping = [450.0, 450.0, 400.0, 0.5, 0.5, 0.1]
    r = http.put("/gains", json={"damping": damping}, headers=AUTH)
    assert r.status_code == 200 and r.json()["damping"] == damping
    r = http.put("/gains", json={"damping": [5000.0] * 6}, headers=AUTH)  # unstable at 1 ms
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "damping"]
    assert http.get("/gains", headers=AUTH).json()["damping"] == damping  # nothing applied

    r = http.post("/start", headers=AUTH)
    assert r.status_code == 200, r.text
    run_id = r.json()["data"]["run_id"]
    r = http.post("/start", headers=AUTH)
    assert r.status_code == 409 and r.json()["detail"]
    phases = set()
    end = time.monotonic() + 120.0
    while time.monotonic() < end:
        s = served.status()
        phases.add(s["phase"])
        if s["state"] not in ("calibrating", "running"):
            break
        time.sleep(0.1)
    assert s["state"] == "idle", s
    assert s["result"] == "ok", s
    assert {"search", "screw_in"} <= phases, phases

    run = _wait_run_recorded(served, run_id)
    assert run["state"] == "finished" and run["success"] is True and run["result"] == "ok"
    assert http.get("/runs", headers=AUTH).json()[0]["id"] == run_id
    csv = http.get(f"/runs/{run_id}/telemetry.csv", headers=AUTH)
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    header = csv.text.splitlines()[0].split(",")
    assert header[:3] == ["t", "phase", "fx"] and len(csv.text.splitlines()) > 100


def test_stop_during_a_run(served: Console) -> None:
    http = served.http
    assert http.post("/start", headers=AUTH).status_code == 200
    served.wait_state({"running"}, 60.0)
    t0 = time.perf_counter()
    r = http.post("/stop", headers=AUTH)
    latency = time.perf_counter() - t0
    assert r.status_code == 200, r.text
    assert r.json()["data"]["applied"] is True
    assert latency < 0.5, latency
    s = served.wait_state({"stopped"}, 5.0)
    assert s["state"] == "stopped"
    assert http.post("/stop", headers=AUTH).status_code == 200  # nothing to stop: still 200
    assert http.post("/reset", headers=AUTH).status_code == 200
    assert served.status()["state"] == "idle"


def test_controller_killed_gives_503_with_reason(served_alone: Console) -> None:
    served = served_alone
    http = served.http
    assert http.post("/start", headers=AUTH).status_code == 200
    os.kill(served.controller_pid, signal.SIGKILL)
    end = time.monotonic() + 5.0
    while time.monotonic() < end:
        r = http.get("/status", headers=AUTH)
        if r.status_code == 503:
            break
        time.sleep(0.05)
    assert r.status_code == 503
    detail = r.json()["detail"]
    assert detail.startswith("controller unreachable: "), detail
    assert len(detail) > len("controller unreachable: ") + 5
    for path in ("start", "stop", "calibrate", "reset"):
        r = http.post(f"/{path}", headers=AUTH)
        assert r.status_code == 503 and r.json()["detail"].startswith("controller unreachable")
    assert http.post("/stop").status_code == 401  # auth first, even now
    runs = http.get("/runs", headers=AUTH)  # straight from SQLite: still there
    assert runs.status_code == 200 and runs.json()[0]["state"] == "running"
    assert http.get("/config", headers=AUTH).json()["viser_port"] == served.viser_port


def test_telemetry_stream_from_the_controller(served: Console) -> None:
    from websockets.sync.client import connect

    url = f"ws://127.0.0.1:{served.api_port}/api/v1/telemetry?rate_hz=20"
    with connect(url, additional_headers=AUTH) as ws:
        hello = json.loads(ws.recv(timeout=5.0))
        assert hello["type"] == "stream" and hello["rate_hz"] == 20
        msgs, t0 = [], time.monotonic()
        while time.monotonic() - t0 < 2.0:
            m = json.loads(ws.recv(timeout=5.0))
            if m["type"] == "telemetry":
                msgs.append((time.monotonic(), m))
    rate = (len(msgs) - 1) / (msgs[-1][0] - msgs[0][0])
    assert 16 < rate < 24, rate
    m = msgs[-1][1]
    assert len(m["q"]) == 6 and len(m["wrench"]) == 6 and len(m["tool_wxyz"]) == 4
