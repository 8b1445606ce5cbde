"""POST /api/v1/stop through server.fast_stop (before FastAPI's routing): the same answers as
the route, the stop forwarded before the body is read, the route still documented."""

from __future__ import annotations

import asyncio
from types import SimpleNamespace

import pytest
from fastapi.testclient import TestClient
from helpers import scratch
from test_server_api import API, AUTH, TOKEN, FakeLink, _wait

from server.app import create_app
from server.commands import Commands
from server.credentials import Credentials
from server.fast_stop import FastStop
from server.settings import ServerSettings

CASES = {
    "no header": ({}, None),
    "wrong token": ({"Authorization": "Bearer wrong-token-xyz"}, None),
    "basic scheme": ({"Authorization": f"Basic {TOKEN}"}, None),
    "empty bearer": ({"Authorization": "Bearer "}, None),
    "idle": (AUTH, None),
    "running": (AUTH, "running"),
    "controller error": (AUTH, "error"),
    "unreachable": (AUTH, "down"),
    "no reply": (AUTH, "hang"),
}


def _answer(fast: bool, headers: dict, setup: str | None) -> tuple[int, dict, str | None, list]:
    link = FakeLink(reachable=setup != "down")
    if setup == "running":
        link.state = "running"
    elif setup == "error":
        link.replies["stop"] = FakeLink._no(500, "RuntimeError: loop thread dead")
    elif setup == "hang":
        link.hang.add("stop")
    s = ServerSettings(token=TOKEN, reconnect_s=0.05, stop_timeout_s=0.1, data_dir=scratch())
    app = create_app(s, link=link)
    if not fast:  # the FastAPI route alone, as before the middleware
        app.user_middleware = [m for m in app.user_middleware if m.cls is not FastStop]
    with TestClient(app) as c:
        if setup != "down":
            _wait(lambda: link.connected)
        r = c.post(f"{API}/stop", headers=headers)
    return r.status_code, r.json(), r.headers.get("www-authenticate"), link.requests


@pytest.mark.parametrize("case", CASES)
def test_fast_path_answers_as_the_route(case: str) -> None:
    """401 (with WWW-Authenticate), 200 with the controller's data or note, 500, 503: status,
    body, header and what reached the controller are those of the FastAPI route."""
    fast, route = _answer(True, *CASES[case]), _answer(False, *CASES[case])
    assert fast == route
    status = fast[0]
    assert status == {"idle": 200, "running": 200, "controller error": 500}.get(
        case, 503 if case in ("unreachable", "no reply") else 401
    )
    assert (fast[3] == [("stop", {})]) == (status in (200, 500, 503) and case != "unreachable")


def _scope(headers: list[tuple[bytes, bytes]], link: FakeLink, method: str = "POST") -> dict:
    state = SimpleNamespace(
        settings=ServerSettings(token=TOKEN, data_dir=scratch()),
        commands=Commands(link),
        credentials=Credentials(None, TOKEN),  # server.auth: the env token, an engineer
    )
    return {
        "type": "http",
        "method": method,
        "path": f"{API}/stop",
        "headers": headers,
        "app": SimpleNamespace(state=state),
    }


def _run(scope: dict, receive) -> tuple[list[dict], list[dict]]:
    """Call FastStop around an app that records what it was given; (sent, passed on)."""
    passed: list[dict] = []

    async def inner(scope, receive, send):
        passed.append(scope)

    sent: list[dict] = []

    async def send(message):
        sent.append(message)

    asyncio.run(FastStop(inner, f"{API}/stop")(scope, receive, send))
    return sent, passed


def test_stop_is_forwarded_before_the_body_is_read() -> None:
    link = FakeLink()
    link.connected = True
    seen_at_receive = []

    async def receive():
        seen_at_receive.append(list(link.requests))
        return {"type": "http.request", "body": b'{"ignored": 1}', "more_body": False}

    sent, passed = _run(_scope([(b"authorization", AUTH["Authorization"].encode())], link), receive)
    assert seen_at_receive[0] == [("stop", {})]  # the stop went out first
    assert passed == []  # FastAPI never saw it
    assert sent[0]["status"] == 200
    assert b'"command":"stop"' in sent[1]["body"]


def test_401_forwards_nothing_and_reads_the_body() -> None:
    link = FakeLink()
    link.connected = True
    chunks = iter([b"a", b"b", b""])

    async def receive():
        body = next(chunks)
        return {"type": "http.request", "body": body, "more_body": bool(body)}

    sent, passed = _run(_scope([], link), receive)
    assert sent[0]["status"] == 401 and link.requests == [] and passed == []
    assert next(chunks, "read to the end") == "read to the end"


@pytest.mark.parametrize("method", ["GET", "PUT"])
def test_other_methods_go_to_the_routes(method: str) -> None:
    async def receive():
        return {"type": "http.request", "body": b"", "more_body": False}

    sent, passed = _run(_scope([], FakeLink(), method), receive)
    assert len(passed) == 1 and sent == []


def test_stop_stays_in_the_openapi_document() -> None:
    link = FakeLink()
    with TestClient(create_app(ServerSettings(token=TOKEN, data_dir=scratch()), link=link)) as c:
        op = c.get("/openapi.json").json()["paths"][f"{API}/stop"]["post"]
        assert set(op["responses"]) == {"200", "401", "503"}
        assert op["summary"] == "Stop now"
