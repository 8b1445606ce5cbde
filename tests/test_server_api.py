"""REST API against a fake controller link (the real link is in tests/test_e2e_api.py)."""

from __future__ import annotations

import asyncio
import json
import tempfile
import threading
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from helpers import scratch
from starlette.websockets import WebSocketDisconnect

from server.app import create_app
from server.settings import ServerSettings

TOKEN = "test-token-123456"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
API = "/api/v1"
GAINS = {
    "mass": [2.0, 2.0, 2.0, 0.01, 0.01, 0.002],
    "damping": [400.0, 400.0, 400.0, 0.5, 0.5, 0.1],
    "stiffness": [5000.0, 5000.0, 5000.0, 20.0, 20.0, 20.0],
    "desired_wrench": [0.0, 0.0, 5.0, 0.0, 0.0, 0.1],
    "filter_cutoff_hz": 50.0,
}


class FakeLink:
    """A controller that answers like pipebolt's: states, 409 refusals, a stability 422."""

    def __init__(self, *, reachable: bool = True, telemetry_hz: float = 0.0, pad: int = 0):
        self.reachable = reachable
        self.connected = False
        self.last_error: str | None = None
        self.telemetry_hz = telemetry_hz
        self.pad = "x" * pad
        self.state = "idle"
        self.gains = json.loads(json.dumps(GAINS))
        self.requests: list[tuple[str, dict]] = []
        self.delay: dict[str, float] = {}  # cmd -> seconds before replying
        self.hang: set[str] = set()  # cmds that never reply
        self.replies: dict[str, dict] = {}  # cmd -> canned reply
        self.seq = 0

    async def connect(self) -> None:
        if not self.reachable:
            self.last_error = "connect to ws://127.0.0.1:1: connection refused"
            raise ConnectionRefusedError(self.last_error)
        self.connected = True

    async def close(self) -> None:
        self.connected = False

    async def next_message(self) -> dict:
        if self.telemetry_hz <= 0:
            await asyncio.Event().wait()
        # on absolute deadlines, as the real link sends, so a loaded machine keeps the mean rate
        loop = asyncio.get_running_loop()
        self._next_t = max(getattr(self, "_next_t", 0.0), loop.time() - 0.1)
        self._next_t += 1.0 / self.telemetry_hz
        await asyncio.sleep(self._next_t - loop.time())
        self.seq += 1
        return {"type": "telemetry", "seq": self.seq, "t": self.seq * 0.02, "pad": self.pad}

    async def request(self, cmd: str, args: dict | None = None, timeout: float = 5.0) -> dict:
        self.requests.append((cmd, args or {}))
        if cmd in self.hang:
            await asyncio.sleep(timeout)
            raise TimeoutError
        await asyncio.sleep(self.delay.get(cmd, 0.0))
        if cmd in self.replies:
            return self.replies[cmd]
        return getattr(self, f"_{cmd}")(args or {})

    @staticmethod
    def _ok(data: dict | None = None) -> dict:
        return {"ok": True, "status": 200, "data": data or {}}

    @staticmethod
    def _no(status: int, error: str, field: str = "") -> dict:
        return {"ok": False, "status": status, "error": error, "field": field, "data": {}}

    def _status(self, args: dict) -> dict:
        fault = {"reason": "force_limit: |f| = 52 N > 40 N"} if self.state == "fault" else None
        return self._ok(
            {
                "state": self.state,
                "phase": "search" if self.state == "running" else None,
                "result": None,
                "backend": "sim",
                "loop": {"period_s": 0.001, "cycles": 1234, "overruns": 0, "p99_s": 2e-4},
                "fault": fault,
            }
        )

    def _start(self, args: dict) -> dict:
        if self.state in ("running", "calibrating", "fault"):
            return self._no(409, f"cannot start while {self.state}")
        self.state = "running"
        return self._ok({"state": "running"})

    def _resume(self, args: dict) -> dict:
        if self.state != "paused":
            return self._no(409, f"nothing to resume ({self.state}): only a paused run resumes")
        self.state = "running"
        return self._ok({"state": "running"})

    def _stop(self, args: dict) -> dict:
        if self.state not in ("running", "calibrating"):
            return self._no(409, f"nothing to stop ({self.state})")
        self.state = "stopped"
        return self._ok({"state": "stopped"})

    def _calibrate(self, args: dict) -> dict:
        if self.state not in ("idle", "stopped"):
            return self._no(409, f"cannot calibrate while {self.state}")
        self.state = "calibrating"
        return self._ok({"state": "calibrating"})

    def _reset(self, args: dict) -> dict:
        if self.state in ("running", "calibrating"):
            return self._no(409, f"cannot reset while {self.state}; stop first")
        self.state = "idle"
        return self._ok({"state": "idle"})

    def _get_gains(self, args: dict) -> dict:
        return self._ok(self.gains)

    def _set_gains(self, args: dict) -> dict:
        # the controller's stability check, dt (2 B + dt K) < 4 * 0.9 M with dt = 1 ms
        new = {**self.gains, **args}
        for i in range(6):
            m, b, k = new["mass"][i], new["damping"][i], new["stiffness"][i]
            if 1e-3 * (2 * b + 1e-3 * k) >= 3.6 * m:
                return self._no(422, f"damping[{i}]: unstable at dt = 1 ms", "damping")
        self.gains = new
        return self._ok(self.gains)


def make_client(link: FakeLink, *, runstore=None, **settings) -> TestClient:
    """The app on a fake link, its data dir (audit log, runs) a fresh temporary folder."""
    settings = {"reconnect_s": 0.05, "request_timeout_s": 0.5, **settings}
    settings.setdefault("data_dir", Path(tempfile.mkdtemp(prefix="pipebolt-api-")))
    s = ServerSettings(token=TOKEN, **{"data_dir": scratch(), **settings})
    return TestClient(create_app(s, link=link, runstore=runstore))


@pytest.fixture
def link() -> FakeLink:
    return FakeLink()


@pytest.fixture
def client(link: FakeLink):
    with make_client(link) as c:
        _wait(lambda: link.connected)
        yield c


def _wait(cond, timeout: float = 2.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.01)


# ---- status --------------------------------------------------------------------------------
def test_status_200(client: TestClient) -> None:
    r = client.get(f"{API}/status", headers=AUTH)
    assert r.status_code == 200
    body = r.json()
    assert body["state"] == "idle" and body["backend"] == "sim" and body["fault"] is None
    assert body["loop"] == {"period_s": 0.001, "cycles": 1234, "overruns": 0, "p99_s": 2e-4}


def test_status_fault_reason(client: TestClient, link: FakeLink) -> None:
    link.state = "fault"
    body = client.get(f"{API}/status", headers=AUTH).json()
    assert body["state"] == "fault" and body["fault"]["reason"].startswith("force_limit")


def test_status_503_when_controller_down() -> None:
    with make_client(FakeLink(reachable=False)) as c:
        r = c.get(f"{API}/status", headers=AUTH)
    assert r.status_code == 503
    assert r.json() == {
        "detail": "controller unreachable: connect to ws://127.0.0.1:1: connection refused"
    }


def test_503_when_controller_does_not_answer(client: TestClient, link: FakeLink) -> None:
    link.hang.add("status")
    r = client.get(f"{API}/status", headers=AUTH)
    assert r.status_code == 503
    assert r.json() == {"detail": "controller unreachable: no reply to 'status' within 0.5 s"}


# ---- commands ------------------------------------------------------------------------------
@pytest.mark.parametrize("path", ["start", "stop", "calibrate", "reset"])
@pytest.mark.parametrize(
    "headers",
    [{}, {"Authorization": "Bearer wrong-token-xyz"}, {"Authorization": f"Basic {TOKEN}"}],
)
def test_commands_401_and_nothing_forwarded(client, link, path, headers) -> None:
    link.requests.clear()
    r = client.post(f"{API}/{path}", headers=headers)
    assert r.status_code == 401
    assert r.headers["www-authenticate"] == "Bearer"
    assert "bearer token" in r.json()["detail"]
    assert link.requests == []


def test_start_then_409(client: TestClient, link: FakeLink) -> None:
    r = client.post(f"{API}/start", headers=AUTH)
    assert r.status_code == 200
    assert r.json() == {"accepted": True, "command": "start", "data": {"state": "running"}}
    r = client.post(f"{API}/start", headers=AUTH)
    assert r.status_code == 409 and r.json() == {"detail": "cannot start while running"}
    r = client.post(f"{API}/reset", headers=AUTH)
    assert r.status_code == 409 and "stop first" in r.json()["detail"]


def test_start_in_fault_409_then_reset(client: TestClient, link: FakeLink) -> None:
    link.state = "fault"
    assert client.post(f"{API}/start", headers=AUTH).status_code == 409
    assert client.post(f"{API}/calibrate", headers=AUTH).status_code == 409
    assert client.post(f"{API}/reset", headers=AUTH).status_code == 200
    assert client.post(f"{API}/calibrate", headers=AUTH).status_code == 200
    assert link.state == "calibrating"


def test_stop_always_200(client: TestClient, link: FakeLink) -> None:
    r = client.post(f"{API}/stop", headers=AUTH)  # idle: nothing to stop, still accepted
    assert r.status_code == 200 and r.json()["data"]["note"] == "nothing to stop (idle)"
    client.post(f"{API}/start", headers=AUTH)
    r = client.post(f"{API}/stop", headers=AUTH)
    assert r.status_code == 200 and r.json()["data"] == {"state": "stopped"}


def test_stop_controller_error_is_500(client: TestClient, link: FakeLink) -> None:
    link.replies["stop"] = FakeLink._no(500, "RuntimeError: loop thread dead")
    r = client.post(f"{API}/stop", headers=AUTH)
    assert r.status_code == 500 and r.json() == {"detail": "RuntimeError: loop thread dead"}


def test_docs_page(client: TestClient) -> None:
    assert client.get("/docs").status_code == 200


def test_commands_503_when_down() -> None:
    link = FakeLink(reachable=False)
    with make_client(link) as c:
        for path in ("start", "stop", "calibrate", "reset"):
            r = c.post(f"{API}/{path}", headers=AUTH)
            assert r.status_code == 503
            assert r.json()["detail"].startswith("controller unreachable: ")
        assert c.put(f"{API}/gains", json={"mass": GAINS["mass"]}, headers=AUTH).status_code == 503
    assert link.requests == []


def test_stop_does_not_wait_behind_a_slow_request(client: TestClient, link: FakeLink) -> None:
    link.delay["calibrate"] = 1.0
    slow = threading.Thread(target=lambda: client.post(f"{API}/calibrate", headers=AUTH))
    slow.start()
    _wait(lambda: ("calibrate", {}) in link.requests)
    t0 = time.perf_counter()
    r = client.post(f"{API}/stop", headers=AUTH)
    dt = time.perf_counter() - t0
    slow.join()
    assert r.status_code == 200
    assert dt < 0.2, f"stop took {dt:.3f} s behind a 1 s request"


def test_stop_has_its_own_short_timeout(link: FakeLink) -> None:
    link.hang.add("stop")
    with make_client(link, stop_timeout_s=0.1, request_timeout_s=3.0) as c:
        _wait(lambda: link.connected)
        t0 = time.perf_counter()
        r = c.post(f"{API}/stop", headers=AUTH)
        assert time.perf_counter() - t0 < 1.5  # not the 3 s of the other commands
    assert r.status_code == 503 and "within 0.1 s" in r.json()["detail"]


# ---- gains ---------------------------------------------------------------------------------
def test_get_gains(client: TestClient) -> None:
    r = client.get(f"{API}/gains", headers=AUTH)
    assert r.status_code == 200 and r.json() == GAINS


def test_put_gains_partial(client: TestClient, link: FakeLink) -> None:
    damping = [300.0, 300.0, 200.0, 0.4, 0.4, 0.08]
    r = client.put(f"{API}/gains", json={"damping": damping}, headers=AUTH)
    assert r.status_code == 200
    assert r.json() == {**GAINS, "damping": damping}
    assert link.requests[-1] == ("set_gains", {"damping": damping})
    r = client.put(f"{API}/gains", json={"filter_cutoff_hz": 20}, headers=AUTH)
    assert r.json()["filter_cutoff_hz"] == 20 and r.json()["damping"] == damping


def test_put_gains_401_nothing_applied(client: TestClient, link: FakeLink) -> None:
    link.requests.clear()
    for headers in ({}, {"Authorization": "Bearer nope-nope-nope"}):
        r = client.put(f"{API}/gains", json={"mass": [1] * 6}, headers=headers)
        assert r.status_code == 401
        # a bad body without a token is still 401: auth is checked first
        r = client.put(f"{API}/gains", json={"mass": [-1] * 6}, headers=headers)
        assert r.status_code == 401
    assert link.requests == [] and link.gains == GAINS


FINITE_POS = "must be finite and > 0"
BAD_VALUES = [
    ({"mass": [2, 2, -1, 0.01, 0.01, 0.002]}, "mass", f"mass[2] (z) = -1.0 kg: {FINITE_POS}"),
    ({"mass": [2, 2, 2, 0.01, 0.01, 0]}, "mass", f"mass[5] (rz) = 0.0 kg*m^2: {FINITE_POS}"),
    ({"damping": [0, 1, 1, 1, 1, 1]}, "damping", f"damping[0] (x) = 0.0 N*s/m: {FINITE_POS}"),
    (
        {"stiffness": [1, 1, 1, -0.5, 1, 1]},
        "stiffness",
        "stiffness[3] (rx) = -0.5 N*m/rad: must be finite and >= 0",
    ),
    ({"filter_cutoff_hz": 0}, "filter_cutoff_hz", f"filter_cutoff_hz = 0.0 Hz: {FINITE_POS}"),
    ({"filter_cutoff_hz": -3}, "filter_cutoff_hz", FINITE_POS),
]


@pytest.mark.parametrize(("body", "field", "text"), BAD_VALUES)
def test_put_gains_422_names_field_and_range(client, link, body, field, text) -> None:
    link.requests.clear()
    r = client.put(f"{API}/gains", json=body, headers=AUTH)
    assert r.status_code == 422
    (err,) = r.json()["detail"]
    assert err["loc"][:2] == ["body", field]
    assert text in err["msg"]
    assert link.requests == [] and link.gains == GAINS


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_put_gains_422_not_finite(client, link, literal) -> None:
    body = f'{{"desired_wrench": [0, 0, {literal}, 0, 0, 0]}}'
    headers = {**AUTH, "content-type": "application/json"}
    r = client.put(f"{API}/gains", content=body, headers=headers)
    assert r.status_code == 422
    (err,) = r.json()["detail"]
    assert err["loc"] == ["body", "desired_wrench"]
    assert "desired_wrench[2] (z)" in err["msg"] and "must be finite" in err["msg"]
    assert err["input"] == [0, 0, None, 0, 0, 0]  # JSON has no NaN: written as null
    assert link.gains == GAINS


@pytest.mark.parametrize(
    ("body", "loc"),
    [
        ({"mass": [1, 2, 3]}, ["body", "mass"]),  # wrong length
        ({"mass": [1] * 7}, ["body", "mass"]),
        ({"mass": ["a", 1, 1, 1, 1, 1]}, ["body", "mass", 0]),
        ({"masss": [1] * 6}, ["body", "masss"]),  # unknown field
    ],
)
def test_put_gains_422_shape(client, link, body, loc) -> None:
    r = client.put(f"{API}/gains", json=body, headers=AUTH)
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == loc
    assert link.gains == GAINS


def test_put_gains_one_bad_field_applies_nothing(client, link) -> None:
    body = {"damping": [300.0] * 3 + [0.4] * 3, "stiffness": [1, 1, 1, 1, 1, -1]}
    r = client.put(f"{API}/gains", json=body, headers=AUTH)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:2] == ["body", "stiffness"]
    assert link.gains == GAINS


def test_put_gains_empty_422(client, link) -> None:
    r = client.put(f"{API}/gains", json={}, headers=AUTH)
    assert r.status_code == 422
    assert r.json()["detail"][0]["msg"].startswith("nothing to change: give any of mass,")


def test_put_gains_controller_422_passed_through(client, link) -> None:
    # finite and positive, but unstable at the controller's 1 ms period
    r = client.put(f"{API}/gains", json={"damping": [5000.0] * 6}, headers=AUTH)
    assert r.status_code == 422
    (err,) = r.json()["detail"]
    assert err == {
        "type": "controller",
        "loc": ["body", "damping"],
        "msg": "damping[0]: unstable at dt = 1 ms",
    }
    assert link.gains == GAINS


# ---- runs ----------------------------------------------------------------------------------
@pytest.fixture
def store(tmp_path):
    runstore = pytest.importorskip("pipebolt.runstore", reason="pipebolt/runstore.py not there")
    with runstore.RunStore(tmp_path / "runs.sqlite", owner=True) as s:
        yield s


def test_runs_come_in_pages(store, link: FakeLink) -> None:
    ids = [store.create_run() for _ in range(5)]
    with make_client(link, runstore=store) as c:
        page = c.get(f"{API}/runs", params={"limit": 2}, headers=AUTH).json()
        assert [r["id"] for r in page] == ids[:-3:-1]  # the newest two
        more = c.get(f"{API}/runs", params={"limit": 2, "before": page[-1]["id"]}, headers=AUTH)
        assert [r["id"] for r in more.json()] == ids[-3:-5:-1]
        assert len(c.get(f"{API}/runs", headers=AUTH).json()) == 5  # no limit: all (<= 1000)
        for bad in ({"limit": 0}, {"limit": 1001}, {"before": 0}, {"limit": "many"}):
            r = c.get(f"{API}/runs", params=bad, headers=AUTH)
            assert r.status_code == 422, bad
            assert r.json()["detail"][0]["loc"] == ["query", next(iter(bad))]


def test_runs_from_a_real_runstore(store, link: FakeLink) -> None:
    done = store.create_run({"hole_offset_mm": [1.0, 0.5]})
    csv = b"t,phase,fx\n0.0,0,0.1\n0.01,1,0.2\n"
    store.finish_run(done, "finished", "ok", True, {"turns": 1.0}, csv)
    live = store.create_run()
    link.reachable = False  # /runs answers without the controller
    with make_client(link, runstore=store) as c:
        runs = c.get(f"{API}/runs", headers=AUTH).json()
        assert [r["id"] for r in runs] == [live, done]
        assert runs[1]["state"] == "finished" and runs[1]["success"] is True
        assert runs[1]["has_telemetry"] and not runs[0]["has_telemetry"]
        one = c.get(f"{API}/runs/{done}", headers=AUTH).json()
        assert one["summary"] == {"turns": 1.0} and one["result"] == "ok"
        r = c.get(f"{API}/runs/{done}/telemetry.csv", headers=AUTH)
        assert r.status_code == 200 and r.content == csv
        assert r.headers["content-type"].startswith("text/csv")
        assert f"run-{done}-telemetry.csv" in r.headers["content-disposition"]
        r = c.get(f"{API}/runs/{live}/telemetry.csv", headers=AUTH)
        assert r.status_code == 404 and r.json() == {"detail": f"run {live} has no telemetry yet"}
        for path in ("runs/999", "runs/999/telemetry.csv"):
            r = c.get(f"{API}/{path}", headers=AUTH)
            assert r.status_code == 404 and r.json() == {"detail": "run 999 not found"}
        assert c.get(f"{API}/runs/abc", headers=AUTH).status_code == 422


def test_runs_default_store_in_data_dir(tmp_path, link: FakeLink) -> None:
    pytest.importorskip("pipebolt.runstore", reason="pipebolt/runstore.py not there")
    with make_client(link, data_dir=tmp_path / "data") as c:
        assert c.get(f"{API}/runs", headers=AUTH).json() == []
    assert (tmp_path / "data" / "runs.sqlite").exists()


# ---- reads: a viewer token by default, open only when protect_reads is off ----------------
def test_reads_need_a_token_by_default(client: TestClient) -> None:
    for path in ("status", "gains", "runs", "config"):
        r = client.get(f"{API}/{path}")
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer", path
    with pytest.raises(WebSocketDisconnect) as exc, client.websocket_connect(f"{API}/telemetry"):
        pass
    assert exc.value.code == 1008
    with client.websocket_connect(f"{API}/telemetry?token={TOKEN}") as ws:
        assert ws.receive_json()["type"] == "stream"


def test_open_reads(link: FakeLink) -> None:
    """protect_reads=False (a trusted network): reads without a token; commands still need
    one, a wrong token is still refused, and stop is never anonymous."""
    with make_client(link, protect_reads=False) as c:
        _wait(lambda: link.connected)
        for path in ("status", "gains", "runs", "config"):
            assert c.get(f"{API}/{path}").status_code == 200, path
        wrong = {"Authorization": "Bearer wrong-token-xyz"}
        assert c.get(f"{API}/status", headers=wrong).status_code == 401
        with c.websocket_connect(f"{API}/telemetry") as ws:
            assert ws.receive_json()["type"] == "stream"
        for path in ("start", "stop", "calibrate", "reset"):
            assert c.post(f"{API}/{path}").status_code == 401
        assert c.get(f"{API}/audit").status_code == 401
    assert link.requests == [("status", {}), ("get_gains", {})]


def test_config(client: TestClient) -> None:
    body = client.get(f"{API}/config", headers=AUTH).json()
    bounds = body.pop("gain_bounds")
    axes = body.pop("axes")
    assert body == {"viser_port": 8080, "telemetry_rate_hz": 30.0, "api_version": "1"}
    assert axes == ["x", "y", "z", "rx", "ry", "rz"]
    assert list(bounds) == list(GAINS)  # every field of GET /gains, in order
    assert {k: (b["size"], b["gt"], b["ge"]) for k, b in bounds.items()} == {
        "mass": (6, 0.0, None),
        "damping": (6, 0.0, None),
        "stiffness": (6, None, 0.0),
        "desired_wrench": (6, None, None),
        "filter_cutoff_hz": (1, 0.0, None),
    }
    assert bounds["mass"]["units"] == ["kg", "kg*m^2"] and bounds["mass"]["allowed"] == (
        "finite and > 0"
    )
    assert "[kg]" in bounds["mass"]["description"]


def test_gain_bounds_in_the_openapi_schema(client: TestClient) -> None:
    schemas = client.get("/openapi.json").json()["components"]["schemas"]
    for name in ("Gains", "GainsUpdate"):
        props = schemas[name]["properties"]
        mass = props["mass"] if name == "Gains" else props["mass"]["anyOf"][0]
        assert mass["items"]["exclusiveMinimum"] == 0 and mass["minItems"] == 6
        stiffness = props["stiffness"] if name == "Gains" else props["stiffness"]["anyOf"][0]
        assert stiffness["items"]["minimum"] == 0


def test_openapi_documents_codes(client: TestClient) -> None:
    paths = client.get("/openapi.json").json()["paths"]
    start = set(paths[f"{API}/start"]["post"]["responses"])
    assert start == {"200", "400", "401", "403", "409", "422", "503"}  # 400: not JSON text
    assert set(paths[f"{API}/stop"]["post"]["responses"]) == {"200", "401", "503"}
    want = {"200", "400", "401", "403", "422", "503"}
    assert set(paths[f"{API}/gains"]["put"]["responses"]) == want
    assert "404" in paths[f"{API}/runs/{{run_id}}"]["get"]["responses"]
    run_id = paths[f"{API}/runs/{{run_id}}"]["get"]["parameters"][0]["schema"]
    assert run_id["maximum"] == 2**63 - 1  # SQLite's INTEGER: beyond it a 422, not a 500
    assert all(op.get("summary") for p in paths.values() for op in p.values())
    props = client.get("/openapi.json").json()["components"]["schemas"]["GainsUpdate"]["properties"]
    assert "[kg]" in props["mass"]["description"]


# ---- telemetry websocket -------------------------------------------------------------------
def _receive_for(ws, seconds: float) -> list[tuple[float, dict, int]]:
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        text = ws.receive_text()
        out.append((time.monotonic(), json.loads(text), len(text)))
    return out


def _source_rate(msgs) -> float:
    """The link's rate seen through the seq numbers of the messages received."""
    msgs = [m for m in msgs if m[1].get("type") == "telemetry"]
    return (msgs[-1][1]["seq"] - msgs[0][1]["seq"]) / (msgs[-1][0] - msgs[0][0])


def _rate(msgs) -> float:
    msgs = [m for m in msgs if m[1].get("type") == "telemetry"]
    return (len(msgs) - 1) / (msgs[-1][0] - msgs[0][0])


@pytest.mark.parametrize(("asked", "expected"), [(None, 30.0), (10.0, 10.0), (25.0, 25.0)])
def test_telemetry_decimated_to_the_asked_rate(asked, expected) -> None:
    link = FakeLink(telemetry_hz=50.0)
    query = "" if asked is None else f"?rate_hz={asked}"
    with make_client(link) as c, c.websocket_connect(f"{API}/telemetry{query}", headers=AUTH) as ws:
        hello = ws.receive_json()
        assert hello == {"type": "stream", "rate_hz": expected, "budget_bytes_per_s": 100000.0}
        msgs = _receive_for(ws, 1.5)
    rate, source = _rate(msgs), _source_rate(msgs)
    # a loaded machine slows the fake source as well; the API cannot send faster than it
    want = min(expected, source)
    assert abs(rate - want) < 0.15 * want, (rate, source)
    seqs = [m[1]["seq"] for m in msgs]
    assert seqs == sorted(set(seqs))  # newest only, never repeated


def test_telemetry_60hz_is_capped_by_the_source() -> None:
    link = FakeLink(telemetry_hz=50.0)
    with (
        make_client(link) as c,
        c.websocket_connect(f"{API}/telemetry?rate_hz=60", headers=AUTH) as ws,
    ):
        ws.receive_json()
        msgs = [m for m in _receive_for(ws, 1.0) if m[1]["type"] == "telemetry"]
    seqs = [m[1]["seq"] for m in msgs]
    assert len(seqs) >= 0.8 * (seqs[-1] - seqs[0] + 1)  # (nearly) every source message
    assert _rate(msgs) < 55


@pytest.mark.parametrize("bad", ["0", "61", "-5", "abc"])
def test_telemetry_rate_out_of_range_closes_1008(client, bad) -> None:
    with (
        pytest.raises(WebSocketDisconnect) as exc,
        client.websocket_connect(f"{API}/telemetry?rate_hz={bad}", headers=AUTH),
    ):
        pass
    assert exc.value.code == 1008


def test_telemetry_byte_budget_lowers_the_rate() -> None:
    # ~5 kB per message at 30 Hz would be 150 kB/s; the 50 kB/s budget allows ~10 Hz
    link = FakeLink(telemetry_hz=50.0, pad=5000)
    with (
        make_client(link, client_budget_bytes_per_s=50_000) as c,
        c.websocket_connect(f"{API}/telemetry?rate_hz=30", headers=AUTH) as ws,
    ):
        ws.receive_json()
        msgs = _receive_for(ws, 2.0)
    telem = [m for m in msgs if m[1]["type"] == "telemetry"]
    span = telem[-1][0] - telem[0][0]
    bytes_per_s = sum(m[2] for m in telem[1:]) / span
    assert bytes_per_s <= 50_000 * 1.1, bytes_per_s
    rate = _rate(msgs)
    assert 0.8 * min(10.0, _source_rate(msgs)) < rate < 11, rate


def test_telemetry_slow_client_gets_latest_not_backlog() -> None:
    """A client whose socket blocks while 30 messages arrive gets the newest one next, not the
    queue. (TestClient's websocket never blocks a send, so this drives the sender directly.)"""
    from server.hub import TelemetryHub
    from server.routes.telemetry import _pump

    class StalledSocket:
        def __init__(self) -> None:
            self.sent: list[int] = []
            self.blocked = asyncio.Event()
            self.gate = asyncio.Event()

        async def send_text(self, text: str) -> None:
            self.sent.append(json.loads(text)["seq"])
            if len(self.sent) == 1:
                self.blocked.set()
                await self.gate.wait()  # the network stalls

    async def scenario() -> list[int]:
        hub, ws = TelemetryHub(), StalledSocket()
        pump = asyncio.create_task(_pump(ws, hub, hub.add_reader(), 60.0, 1e6))
        hub.publish({"type": "telemetry", "seq": 1})
        await ws.blocked.wait()
        for seq in range(2, 32):
            hub.publish({"type": "telemetry", "seq": seq})
        ws.gate.set()
        await asyncio.sleep(0.1)
        hub.publish({"type": "telemetry", "seq": 32})
        await asyncio.sleep(0.1)
        pump.cancel()
        return ws.sent

    assert asyncio.run(scenario()) == [1, 31, 32]


def test_telemetry_forwards_events() -> None:
    link = FakeLink(reachable=True)
    with make_client(link) as c, c.websocket_connect(f"{API}/telemetry", headers=AUTH) as ws:
        ws.receive_json()
        link.reachable = False
        c.portal.call(link.close)  # the link drops: the server tells the clients
        link.last_error = "connection closed"
        msg = ws.receive_json()
        assert msg == {"type": "event", "kind": "link_down", "reason": "connection closed"}


# ---- the 3D view's interface ---------------------------------------------------------------
def test_view_gets_telemetry_and_guarded_commands(link: FakeLink, tmp_path) -> None:
    """The lifespan starts the view with hub.subscribe and ViewCommands; its buttons block in
    their own thread and get (ok, message), the same answers as the REST API."""
    link.telemetry_hz = 50.0
    started: dict = {}

    class Handle:
        stopped = False

        def stop(self) -> None:
            Handle.stopped = True

    def start_view(host, port, subscribe, commands):
        started.update(host=host, port=port, commands=commands, got=[])
        started["unsubscribe"] = subscribe(started["got"].append)
        return Handle()

    s = ServerSettings(token=TOKEN, reconnect_s=0.05, viser_port=0, data_dir=tmp_path)
    with TestClient(create_app(s, link=link, start_view=start_view)):
        _wait(lambda: len(started["got"]) >= 5)
        assert all(m["type"] == "telemetry" for m in started["got"])
        commands = started["commands"]
        results = []
        t = threading.Thread(
            target=lambda: results.extend(
                [commands.start(), commands.start(), commands.stop(), commands.reset()]
            )
        )
        t.start()
        t.join(5.0)
        assert results == [
            (True, ""),
            (False, "cannot start while running"),
            (True, ""),
            (True, ""),
        ]
        link.connected, link.reachable = False, False
        link.last_error = "connection closed"
        assert commands.stop() == (False, "controller unreachable: connection closed")
    assert Handle.stopped and started["port"] == 0
