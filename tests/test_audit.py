"""The audit log (server.audit): an entry for every mutating request, accepted or refused, with
the body's digest; GET /api/v1/audit; the table shared with the controller's run writes; and a
database that cannot be written (the requests go on, the error shows in /status)."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import threading

import pytest
from fastapi.testclient import TestClient
from test_server_api import API, TOKEN, FakeLink, _wait

from pipebolt.runstore import RunStore
from pipebolt.tokens_file import Role, TokensFile, make_entry
from server.app import create_app
from server.audit import AuditLog
from server.settings import ServerSettings

VIEWER = "val-viewer-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture(scope="module")
def viewer_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("tokens")
    with TokensFile.in_dir(d).editing() as entries:
        entries.append(make_entry("val", Role.VIEWER, VIEWER))
    return (d / "tokens.json").read_text()


@pytest.fixture
def link() -> FakeLink:
    return FakeLink()


@pytest.fixture
def client(tmp_path, viewer_file, link):
    (tmp_path / "tokens.json").write_text(viewer_file)
    s = ServerSettings(token=TOKEN, data_dir=tmp_path, reconnect_s=0.05)
    with TestClient(create_app(s, link=link)) as c:
        _wait(lambda: link.connected)
        yield c


def entries(c: TestClient, **query) -> list[dict]:
    assert c.app.state.audit.flush()
    r = c.get(f"{API}/audit", params=query, headers=AUTH)
    assert r.status_code == 200, r.text
    return r.json()["entries"]


def sha(body: bytes) -> str:
    return hashlib.sha256(body).hexdigest()


def test_accepted_and_refused_requests_are_recorded(client, link) -> None:
    viewer = {"Authorization": f"Bearer {VIEWER}"}
    bad_gains = json.dumps({"mass": [-1] * 6}).encode()
    good_gains = json.dumps({"filter_cutoff_hz": 40}).encode()
    json_type = {"content-type": "application/json"}
    assert client.post(f"{API}/start", headers=AUTH).status_code == 200
    assert client.post(f"{API}/start", headers=AUTH).status_code == 409
    assert client.post(f"{API}/start").status_code == 401
    wrong = {"Authorization": "Bearer nope-0123456789"}
    assert client.post(f"{API}/start", headers=wrong).status_code == 401
    assert client.post(f"{API}/start", headers=viewer).status_code == 403
    r = client.put(f"{API}/gains", content=bad_gains, headers={**AUTH, **json_type})
    assert r.status_code == 422
    r = client.put(f"{API}/gains", content=good_gains, headers={**viewer, **json_type})
    assert r.status_code == 403
    r = client.put(f"{API}/gains", content=good_gains, headers={**AUTH, **json_type})
    assert r.status_code == 200
    client.get(f"{API}/status", headers=AUTH)  # reads are not audited
    got = entries(client)
    rows = [(e["who"], e["role"], e["route"], e["status"]) for e in reversed(got)]
    assert rows == [
        ("engineer", "engineer", "POST /api/v1/start", 200),
        ("engineer", "engineer", "POST /api/v1/start", 409),
        ("-", "-", "POST /api/v1/start", 401),
        ("-", "-", "POST /api/v1/start", 401),
        ("val", "viewer", "POST /api/v1/start", 403),
        ("engineer", "engineer", "PUT /api/v1/gains", 422),
        ("val", "viewer", "PUT /api/v1/gains", 403),
        ("engineer", "engineer", "PUT /api/v1/gains", 200),
    ]
    by_status = {e["status"]: e for e in got}
    assert by_status[409]["detail"] == "cannot start while running"
    assert by_status[403]["detail"].startswith("needs the ")
    assert got[-3]["detail"] == "missing bearer token"
    assert got[-4]["detail"] == "missing or wrong bearer token"
    assert (
        by_status[422]["detail"].startswith("mass: ")
        and "must be finite and > 0" in (by_status[422]["detail"])
    )
    assert by_status[200]["detail"] == ""
    # the digest of the body as sent, also when the route refused it before reading it
    assert got[0]["body_sha256"] == sha(good_gains)  # accepted
    assert got[1]["body_sha256"] == sha(good_gains)  # 403 before the body was read
    assert got[2]["body_sha256"] == sha(bad_gains)
    assert got[-1]["body_sha256"] == sha(b"")
    for e in got:
        assert e["client"] == "testclient" and e["at"].endswith("+00:00")


def test_unknown_routes_and_logout_are_recorded_too(client) -> None:
    assert client.post(f"{API}/nowhere", content=b"x").status_code in (404, 405)
    assert client.delete(f"{API}/session").status_code == 204
    got = entries(client)
    assert [(e["route"], e["who"]) for e in got] == [
        ("DELETE /api/v1/session", "-"),
        ("POST /api/v1/nowhere", "-"),
    ]
    assert got[1]["body_sha256"] == sha(b"x")


def test_accepted_heartbeats_are_not_recorded_refused_ones_are(client) -> None:
    for _ in range(3):
        assert client.post(f"{API}/heartbeat", headers=AUTH).status_code == 204
    assert client.post(f"{API}/heartbeat").status_code == 401
    assert [(e["route"], e["status"]) for e in entries(client)] == [("POST /api/v1/heartbeat", 401)]


def test_paging_and_filters(client) -> None:
    for _ in range(5):
        client.post(f"{API}/stop", headers=AUTH)
        client.post(f"{API}/stop")
    every = entries(client, limit=100)
    ids = [e["id"] for e in every]
    assert len(every) == 10 and ids == sorted(ids, reverse=True)
    r = client.get(f"{API}/audit", params={"limit": 4}, headers=AUTH).json()
    assert [e["id"] for e in r["entries"]] == [e["id"] for e in every[:4]]
    nxt = client.get(f"{API}/audit", params={"limit": 4, "before": r["next_before"]}, headers=AUTH)
    assert [e["id"] for e in nxt.json()["entries"]] == [e["id"] for e in every[4:8]]
    assert {e["who"] for e in entries(client, who="-")} == {"-"}
    assert len(entries(client, status=401)) == 5


def test_audit_is_for_engineers(client) -> None:
    assert client.get(f"{API}/audit").status_code == 401
    r = client.get(f"{API}/audit", headers={"Authorization": f"Bearer {VIEWER}"})
    assert r.status_code == 403 and r.json()["needed_role"] == "engineer"


def test_the_lease_helper_can_record_controller_events(client) -> None:
    client.app.state.audit.record(
        who="controller",
        role="-",
        client="-",
        route="EVENT link_lost",
        body_sha256="",
        status=0,
        detail="no renewal for 1.0 s: hold",
    )
    (e,) = entries(client)
    assert (e["who"], e["route"]) == ("controller", "EVENT link_lost")
    assert e["detail"] == "no renewal for 1.0 s: hold"


WRITER = """
import sys
from pipebolt.runstore import RunStore
with RunStore(sys.argv[1], owner=True) as store:
    for i in range(int(sys.argv[2])):
        run = store.create_run({"i": i})
        store.finish_run(run, "finished", "ok", True, {"i": i}, b"t,fx\\n" * 2000)
print("done")
"""


def test_coexists_with_the_controllers_run_writes(tmp_path) -> None:
    """The controller process writes runs while the server writes audit entries into the same
    file: every row of both arrives, and neither side sees an error."""
    db = tmp_path / "runs.sqlite"
    RunStore(db, owner=True).close()
    runs, audits = 150, 1500
    writer = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(db), str(runs)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    log = AuditLog(db)

    def hammer() -> None:
        for i in range(audits):
            log.record(who="w", role="operator", client="127.0.0.1", route=f"POST /{i}",
                       body_sha256=sha(b""), status=200)  # fmt: skip

    t = threading.Thread(target=hammer)
    t.start()
    out, err = writer.communicate(timeout=120)
    t.join()
    assert log.flush(30.0)
    assert writer.returncode == 0 and out.strip() == "done", err
    assert log.error is None and log.written == audits
    with RunStore(db) as store:
        assert len(store.list_runs(limit=10_000)) == runs
    assert len(log.entries(limit=10_000)) == audits
    log.close()


def test_an_unwritable_database_never_loses_the_request(tmp_path, viewer_file, caplog) -> None:
    (tmp_path / "tokens.json").write_text(viewer_file)
    (tmp_path / "runs.sqlite").mkdir()  # sqlite cannot open a directory
    link = FakeLink()
    s = ServerSettings(token=TOKEN, data_dir=tmp_path, reconnect_s=0.05)
    with TestClient(create_app(s, link=link)) as c:
        _wait(lambda: link.connected)
        assert c.post(f"{API}/start", headers=AUTH).status_code == 200
        assert c.post(f"{API}/stop", headers=AUTH).status_code == 200
        audit = c.app.state.audit
        assert audit.flush()
        health = c.get(f"{API}/status", headers=AUTH).json()["audit"]
        assert health["ok"] is False and "runs.sqlite" in health["error"]
        assert health["pending"] == 2
        assert "audit (not yet stored)" in caplog.text and "POST /api/v1/start" in caplog.text
        (tmp_path / "runs.sqlite").rmdir()  # the disk is back: the queued entries go in
        _wait(lambda: audit.error is None and audit.written == 2, timeout=10.0)
        assert c.get(f"{API}/status", headers=AUTH).json()["audit"]["ok"] is True
        routes = [e["route"] for e in entries(c)]
        assert routes == ["POST /api/v1/stop", "POST /api/v1/start"]
