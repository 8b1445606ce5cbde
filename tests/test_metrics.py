"""GET /metrics (server/metrics.py, server/routes/metrics.py): the Prometheus exposition parsed
back with prometheus_client's parser: names, types and labels; runs counted from the run store;
fault and link-loss events counted; the loop counters monotonic across a controller restart; a
viewer token needed unless the metrics are open. Against test_server_api's fake controller link
and a real RunStore; the last test against a real `pipebolt serve`."""

from __future__ import annotations

import asyncio
import time

import httpx
import pytest
from fastapi.testclient import TestClient
from helpers import Served
from prometheus_client.parser import text_string_to_metric_families
from test_server_api import AUTH, TOKEN, FakeLink, _wait

from pipebolt.runstore import RunStore
from server.app import create_app
from server.metrics import FAULT_KINDS, LoopCounters, fault_kind
from server.settings import ServerSettings

LOOP = {"period_s": 0.001, "cycles": 5000, "overruns": 7, "rate_hz": 999.8}
LOOP |= {"overrun_fraction": 7 / 5000, "max_cycle_us": 412.5, "p99_cycle_us": 180.0}
STATUS = {"state": "idle", "phase": "idle", "result": None, "backend": "sim", "loop": LOOP}
TYPES = {
    "pipebolt_controller_up": "gauge",
    "pipebolt_controller_state": "gauge",
    "pipebolt_loop_cycles": "counter",
    "pipebolt_loop_deadline_misses": "counter",
    "pipebolt_loop_rate_hertz": "gauge",
    "pipebolt_loop_period_seconds": "gauge",
    "pipebolt_loop_cycle_time_seconds": "summary",
    "pipebolt_runs": "counter",
    "pipebolt_faults": "counter",
    "pipebolt_link_losses": "counter",
    "pipebolt_telemetry_clients": "gauge",
    "process_cpu_seconds": "counter",  # prometheus-client's default collectors
    "process_resident_memory_bytes": "gauge",
    "python_info": "gauge",
    "python_gc_collections": "counter",
}


class EventLink(FakeLink):
    """The fake controller with a status of the real shape and events a test feeds in."""

    def __init__(self) -> None:
        super().__init__()
        self.status = {**STATUS, "loop": dict(LOOP)}
        self.messages: asyncio.Queue | None = None

    async def next_message(self) -> dict:
        if self.messages is None:
            self.messages = asyncio.Queue()
        return await self.messages.get()

    def _status(self, args: dict) -> dict:
        return self._ok(self.status)


def _client(tmp_path, link, **settings) -> TestClient:
    s = ServerSettings(token=TOKEN, data_dir=tmp_path, reconnect_s=0.05, **settings)
    return TestClient(create_app(s, link=link))


def _families(text: str) -> dict:
    return {f.name: f for f in text_string_to_metric_families(text)}


def _value(families: dict, family: str, sample: str, **labels: str) -> float:
    for s in families[family].samples:
        if s.name == sample and s.labels == labels:
            return s.value
    raise KeyError(f"{sample}{labels} not in {families[family].samples}")


def _scrape(c: TestClient, headers: dict | None = AUTH) -> dict:
    r = c.get("/metrics", headers=headers)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("text/plain; version=")
    return _families(r.text)


def _feed(c: TestClient, link: EventLink, *messages: dict) -> None:
    _wait(lambda: link.messages is not None)
    for m in messages:
        c.portal.call(link.messages.put, m)  # on the app's event loop
    _wait(lambda: link.messages.empty())
    time.sleep(0.05)  # the feed task handles the last one after taking it


@pytest.fixture
def link() -> EventLink:
    return EventLink()


@pytest.fixture
def client(tmp_path, link):
    with _client(tmp_path, link) as c:
        _wait(lambda: link.connected)
        yield c


def test_names_types_and_labels(client) -> None:
    fams = _scrape(client)
    for name, kind in TYPES.items():
        assert name in fams, name
        assert fams[name].type == kind, (name, fams[name].type)
    assert all(n.startswith(("pipebolt_", "process_", "python_")) for n in fams)
    assert _value(fams, "pipebolt_controller_up", "pipebolt_controller_up") == 1
    assert _value(fams, "pipebolt_controller_state", "pipebolt_controller_state", state="idle") == 1
    assert _value(fams, "pipebolt_loop_rate_hertz", "pipebolt_loop_rate_hertz") == 999.8
    summary = "pipebolt_loop_cycle_time_seconds"
    assert _value(fams, summary, summary, quantile="0.99") == pytest.approx(180e-6)
    assert _value(fams, summary, summary, quantile="1") == pytest.approx(412.5e-6)
    kinds = {s.labels["kind"] for s in fams["pipebolt_faults"].samples}
    assert kinds == {k for _, k in FAULT_KINDS} | {"other"}  # all present from the start, at 0
    assert {s.labels["action"] for s in fams["pipebolt_link_losses"].samples} == {
        "hold",
        "retract",
        "continue",
    }


def test_deadline_misses_match_the_status(client, link) -> None:
    status = client.get("/api/v1/status", headers=AUTH).json()
    fams = _scrape(client)
    misses = "pipebolt_loop_deadline_misses"
    assert _value(fams, misses, misses + "_total") == status["loop"]["overruns"] == 7
    cycles = "pipebolt_loop_cycles"
    assert _value(fams, cycles, cycles + "_total") == status["loop"]["cycles"]


def test_runs_by_result_count_ended_runs(client, tmp_path) -> None:
    with RunStore(tmp_path / "runs.sqlite") as store:  # as the controller records them
        fams = _scrape(client)
        assert fams["pipebolt_runs"].samples == []
        finished = store.create_run({"seed": 1})
        store.finish_run(finished, "finished", "ok", True, {}, None)
        running = store.create_run({"seed": 2})
        fams = _scrape(client)
        assert _value(fams, "pipebolt_runs", "pipebolt_runs_total", result="ok", state="finished")
        assert len(fams["pipebolt_runs"].samples) == 1  # the running one is not counted
        store.finish_run(running, "fault", "sensor_fault", False, {}, None)
        fams = _scrape(client)
        labels = {"result": "sensor_fault", "state": "fault"}
        assert _value(fams, "pipebolt_runs", "pipebolt_runs_total", **labels) == 1


def test_fault_and_link_loss_events_are_counted(client, link) -> None:
    reason = "F/T reading not finite: [nan, 0.0, 0.0, 0.0, 0.0, 0.0]"
    _feed(
        client,
        link,
        {"type": "event", "kind": "fault", "reason": reason, "t": 1.0},
        {"type": "event", "kind": "fault", "reason": "backend fault: drive 3 faulted"},
        {"type": "event", "kind": "link_lost", "action": "hold", "run_id": 1},
        {"type": "telemetry", "seq": 1, "state": "fault"},
    )
    fams = _scrape(client)
    assert _value(fams, "pipebolt_faults", "pipebolt_faults_total", kind="sensor_fault") == 1
    assert _value(fams, "pipebolt_faults", "pipebolt_faults_total", kind="backend_fault") == 1
    assert _value(fams, "pipebolt_faults", "pipebolt_faults_total", kind="other") == 0
    loss = "pipebolt_link_losses"
    assert _value(fams, loss, loss + "_total", action="hold") == 1
    assert _value(fams, loss, loss + "_total", action="retract") == 0


def test_telemetry_clients_gauge(client) -> None:
    with client.websocket_connect("/api/v1/telemetry", headers=AUTH):
        fams = _scrape(client)
        assert _value(fams, "pipebolt_telemetry_clients", "pipebolt_telemetry_clients") == 1
    _wait(lambda: client.app.state.hub.readers == 0)
    fams = _scrape(client)
    assert _value(fams, "pipebolt_telemetry_clients", "pipebolt_telemetry_clients") == 0


def test_loop_counters_keep_growing_across_a_controller_restart(client, link) -> None:
    misses = "pipebolt_loop_deadline_misses"
    assert _value(_scrape(client), misses, misses + "_total") == 7
    link.status["loop"] = {**LOOP, "cycles": 100, "overruns": 2}  # a new controller
    fams = _scrape(client)
    assert _value(fams, misses, misses + "_total") == 7 + 2
    cycles = "pipebolt_loop_cycles"
    assert _value(fams, cycles, cycles + "_total") == 5000 + 100


def test_loop_counters_unit() -> None:
    c = LoopCounters()
    for cycles, overruns in [(10, 1), (20, 3), (5, 0), (8, 2), (8, 2)]:
        c.update(cycles, overruns)
    assert (c.cycles, c.overruns) == (20 + 8, 3 + 2)


def test_fault_kinds_of_the_controllers_reasons() -> None:
    assert fault_kind("control loop stalled: 12.0 ms since the previous cycle") == "loop_stall"
    assert fault_kind("control loop error: ValueError: x") == "loop_error"
    assert fault_kind("no fresh F/T sample for 30 ms (limit 20 ms)") == "sensor_fault"
    assert fault_kind("tool 3.1 mm from its command (limit 2 mm): ...") == "tracking_error"
    assert fault_kind("joint j2 is 0.051 rad from its command") == "tracking_error"
    assert fault_kind("calibration failed: too few poses") == "calibration_failed"
    assert fault_kind("something new") == "other"


def test_controller_down_keeps_the_counters(tmp_path) -> None:
    link = EventLink()
    link.reachable = False
    with _client(tmp_path, link) as c:
        fams = _scrape(c)
        assert _value(fams, "pipebolt_controller_up", "pipebolt_controller_up") == 0
        misses = "pipebolt_loop_deadline_misses"
        assert _value(fams, misses, misses + "_total") == 0
        assert "pipebolt_loop_rate_hertz" not in fams


def test_401_without_a_token_unless_open(tmp_path, link) -> None:
    with _client(tmp_path, link) as c:
        r = c.get("/metrics")
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
        assert (
            c.get("/metrics", headers={"Authorization": "Bearer wrong-token-x"}).status_code == 401
        )
        assert c.get(f"/metrics?token={TOKEN}").status_code == 200  # a scraper's params
        assert "/metrics" not in c.get("/openapi.json").json()["paths"]  # deliberately
    for opened in ({"open_metrics": True}, {"protect_reads": False}):
        with _client(tmp_path, EventLink(), **opened) as c:
            assert c.get("/metrics").status_code == 200, opened
            wrong = {"Authorization": "Bearer wrong-token-x"}
            assert c.get("/metrics", headers=wrong).status_code == 401  # wrong is still wrong
            if "open_metrics" in opened:
                assert c.get("/api/v1/status").status_code == 401  # only the metrics opened


def test_a_scrape_does_not_renew_the_operator_lease(client) -> None:
    renewed = []
    client.app.state.renew_lease = renewed.append
    _scrape(client)
    assert renewed == []
    client.get("/api/v1/status", headers=AUTH)
    assert len(renewed) == 1  # the other reads do


def test_openmetrics_when_asked(client) -> None:
    r = client.get("/metrics", headers={**AUTH, "Accept": "application/openmetrics-text"})
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("application/openmetrics-text")
    assert r.text.rstrip().endswith("# EOF")


@pytest.mark.slow
def test_a_real_controller_run_fault_and_misses(tmp_path) -> None:
    """`pipebolt serve`: a stopped run and a sensor fault counted, the misses within the
    status read before and after the scrape."""
    served = Served(tmp_path, "metrics-e2e-token-0123456789")
    auth = {"Authorization": f"Bearer {served.token}"}
    http = httpx.Client(base_url=served.url, timeout=10.0, headers=auth)
    try:
        assert http.get("/metrics", headers={"Authorization": ""}).status_code == 401

        def state() -> str:
            return http.get("/api/v1/status").json()["state"]

        assert http.post("/api/v1/start").status_code == 200
        _wait(lambda: state() == "running", 60.0)
        assert http.post("/api/v1/stop").status_code == 200
        assert http.post("/api/v1/reset").status_code == 200
        args = {"fault": "sensor_nan", "fault_at": "start"}
        assert http.post("/api/v1/start", json=args).status_code == 200
        _wait(lambda: state() == "fault", 60.0)
        _wait(
            lambda: (
                len([r for r in http.get("/api/v1/runs").json() if r["state"] != "running"]) == 2
            ),
            10.0,
        )
        before = http.get("/api/v1/status").json()
        fams = _families(http.get("/metrics").text)
        after = http.get("/api/v1/status").json()["loop"]["overruns"]
        misses = _value(
            fams, "pipebolt_loop_deadline_misses", "pipebolt_loop_deadline_misses_total"
        )
        assert before["loop"]["overruns"] <= misses <= after
        runs = "pipebolt_runs"
        assert _value(fams, runs, runs + "_total", result="stopped", state="stopped") == 1
        faulted = http.get("/api/v1/runs").json()[0]  # nan from the start: in the calibration
        assert faulted["state"] == "fault"
        assert _value(fams, runs, runs + "_total", result=faulted["result"], state="fault") == 1
        kind = fault_kind(before["fault"]["reason"])
        assert kind != "other", before["fault"]
        assert _value(fams, "pipebolt_faults", "pipebolt_faults_total", kind=kind) == 1
        faults = sum(s.value for s in fams["pipebolt_faults"].samples)
        assert faults == 1
        assert _value(fams, "pipebolt_loop_rate_hertz", "pipebolt_loop_rate_hertz") > 0
    finally:
        http.close()
        served.close()
