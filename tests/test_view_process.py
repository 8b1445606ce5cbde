"""The 3D view in a process of its own (server/view_process.py, server/view_host.py): the
telemetry reaches it, each browser's role crosses the process boundary in its signed ticket,
a panel click is run, audited and answered by the web server, the camera preset crosses with
its reply, the process runs at normal priority even when the loop that starts it is real-time,
it is restarted after a kill -9, and it never outlives its server.

A real uvicorn server (create_app with server.view_process.spawn) runs in a thread; the
controller link is test_view_proxy's stand-in; a raw websocket client plays the browser.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import helpers
import httpx
import msgspec
import pytest
import uvicorn
import websockets
from helpers import scratch
from test_controller_process import fifo_permitted
from test_view_proxy import CAMERA, PROTOCOL, QueuedLink, _messages_until, buttons, telemetry

from pipebolt.pacing import SERVER_FIFO, raise_thread_fifo
from pipebolt.serve_cmd import free_port
from pipebolt.tokens_file import Role, TokensFile, make_entry
from server.app import create_app
from server.settings import ServerSettings
from server.view_channel import encode
from server.view_process import ViewProcess, spawn

ENGINEER = "view-process-engineer-0123"
OPERATOR = "view-process-operator-0123"
VIEWER = "view-process-viewer-012345"
wait_for = helpers.wait_for


class RecordingLink(QueuedLink):
    """QueuedLink that records the commands it is sent; `refuse` maps a command to a status."""

    def __init__(self) -> None:
        super().__init__()
        self.sent: list[str] = []
        self.refuse: dict[str, int] = {}

    async def request(self, cmd: str, args: dict | None = None, timeout: float = 5.0) -> dict:
        self.sent.append(cmd)
        if cmd in self.refuse:
            return {"ok": False, "status": self.refuse[cmd], "error": f"{cmd}: not now"}
        return {"ok": True, "status": 200, "data": {"state": "idle"}}


class Server:
    """fifo: run the server's event loop at SCHED_FIFO SERVER_FIFO, as run_server does."""

    def __init__(self, fifo: bool = False) -> None:
        self.link = RecordingLink()
        data = scratch()
        with TokensFile.in_dir(data).editing() as entries:
            entries += [
                make_entry("olga", Role.OPERATOR, OPERATOR),
                make_entry("vic", Role.VIEWER, VIEWER),
            ]
        settings = ServerSettings(token=ENGINEER, viser_port=0, reconnect_s=0.05, data_dir=data)
        self.app = create_app(settings, link=self.link, spawn_view=spawn)
        self.port = free_port()
        config = uvicorn.Config(self.app, host="127.0.0.1", port=self.port, log_level="warning")
        self.server = uvicorn.Server(config)
        self.loop_policy = "normal"

        def run() -> None:
            if fifo:
                self.loop_policy = raise_thread_fifo(SERVER_FIFO)
            self.server.run()

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()
        end = time.monotonic() + 120
        while not (self.server.started and getattr(self.app.state, "view", None)):
            if time.monotonic() > end or not self.thread.is_alive():
                raise RuntimeError("the server did not start")
            time.sleep(0.05)
        self.view: ViewProcess = self.app.state.view
        assert wait_for(lambda: self.view.ready, timeout=60)
        self.seq = 0

    def publish(self, phase: str, **kw) -> None:
        self.seq += 1
        self.link.queue.put(telemetry(phase, seq=self.seq, **kw))

    def ws_url(self, path: str, token: str) -> str:
        return f"ws://127.0.0.1:{self.port}{path}?token={token}"

    def close(self) -> None:
        self.server.should_exit = True
        self.thread.join(30)


@pytest.fixture(scope="module")
def served():
    s = Server(fifo=fifo_permitted())
    yield s
    s.close()


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    with contextlib.suppress(ChildProcessError):
        done, _ = os.waitpid(pid, os.WNOHANG)
        return done == pid
    return False


async def _until(ws, pred, timeout=15.0) -> list[dict]:
    return await _messages_until(ws, pred, timeout)


def texts(seen: list[dict]) -> str:
    """Every markdown text the view sent: created or updated."""
    out = [str(m.get("props", {}).get("_markdown", "")) for m in seen]
    out += [str(m.get("updates", {}).get("_markdown", "")) for m in seen]
    out += [str(m.get("updates", {}).get("content", "")) for m in seen]
    return "\n".join(out)


def panel_built(seen: list[dict]) -> bool:
    """The panel's last element has come: its buttons have their click handlers by now."""
    return any(m.get("props", {}).get("label", "").startswith("torque") for m in seen)


def button_uuid(seen: list[dict], label: str) -> str:
    (uuid,) = [
        m["uuid"] for m in seen if m["type"] == "GuiButtonMessage" and m["props"]["label"] == label
    ]
    return uuid


def click(uuid: str) -> bytes:
    return msgspec.msgpack.encode(
        {"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": True}}
    )


def click_panel(url: str, clicks: list[tuple[str, str]], before_clicks=None) -> None:
    """Open the standalone view at `url` as a browser does, wait for its whole panel, then
    (after `before_clicks()`) click each button label and wait until the panel shows text."""

    async def go():
        async with websockets.connect(url, subprotocols=[PROTOCOL], max_size=None) as ws:
            await ws.send(msgspec.msgpack.encode(CAMERA))
            seen = await _until(ws, panel_built)
            if before_clicks is not None:
                before_clicks()
            for label, text in clicks:
                await ws.send(click(button_uuid(seen, label)))
                await _until(ws, lambda ms, text=text: text in texts(ms))

    asyncio.run(go())


# ---- the process --------------------------------------------------------------------------
def test_the_view_is_another_process_at_normal_priority(served):
    health = served.view.health()
    pid = health["pid"]
    assert health["ready"] and pid != os.getpid() and not gone(pid)
    with open(f"/proc/{pid}/cmdline", "rb") as f:
        assert b"server.view_host" in f.read()
    if fifo_permitted():
        assert served.loop_policy == f"SCHED_FIFO {SERVER_FIFO}"  # the spawning loop was RT
    threads = os.listdir(f"/proc/{pid}/task")
    assert len(threads) >= 3  # main (the channel), viser's, the viz thread
    for tid in map(int, threads):
        with contextlib.suppress(ProcessLookupError):
            assert os.sched_getscheduler(tid) == os.SCHED_OTHER, tid
            assert os.getpriority(os.PRIO_PROCESS, tid) == 0, tid


def test_telemetry_reaches_the_view(served):
    async def go():
        url = served.ws_url("/view", ENGINEER)
        async with websockets.connect(url, subprotocols=[PROTOCOL], max_size=None) as ws:
            await ws.send(msgspec.msgpack.encode(CAMERA))
            await _until(ws, lambda ms: "STOP" in buttons(ms))
            served.publish("spiral_search", state="running")
            await _until(ws, lambda ms: "`spiral_search`" in texts(ms))

    asyncio.run(go())


# ---- roles and the panel's commands ------------------------------------------------------------
def test_each_browser_gets_the_panel_of_its_role(served):
    async def panel(token: str) -> list[str]:
        url = served.ws_url("/view", token)
        async with websockets.connect(url, subprotocols=[PROTOCOL], max_size=None) as ws:
            await ws.send(msgspec.msgpack.encode(CAMERA))
            seen = await _until(ws, lambda ms: "STOP" in buttons(ms) and "Wrench" in str(ms))
            return buttons(seen)

    assert set(asyncio.run(panel(OPERATOR))) >= {"STOP", "Start", "Calibrate", "Reset"}
    viewer = asyncio.run(panel(VIEWER))
    assert "STOP" in viewer and "Start" not in viewer and "Reset" not in viewer


def audit_rows(served, route: str) -> list[dict]:
    audit = served.app.state.audit
    assert audit.flush(5.0)
    return [e for e in audit.entries(limit=200) if e["route"] == route]


def test_a_click_is_run_audited_and_answered_by_the_server(served):
    served.link.refuse = {"calibrate": 409}

    n_before = len(audit_rows(served, "PANEL start"))
    click_panel(
        served.ws_url("/view", OPERATOR),
        [("Start", "start: ok"), ("Calibrate", "calibrate: refused (calibrate: not now)")],
    )
    assert "start" in served.link.sent and "calibrate" in served.link.sent
    (start, *older) = audit_rows(served, "PANEL start")
    assert len(older) == n_before
    assert (start["who"], start["role"], start["status"], start["client"]) == (
        "olga", "operator", 200, "127.0.0.1"
    )  # fmt: skip
    (calibrate, *_) = audit_rows(served, "PANEL calibrate")
    assert calibrate["status"] == 409 and calibrate["detail"] == "calibrate: not now"


def test_a_viewer_may_stop_from_the_panel(served):
    sent = len(served.link.sent)

    click_panel(served.ws_url("/view", VIEWER), [("STOP", "stop: ok")])
    assert served.link.sent[sent:] == ["stop"]
    (stop, *_) = audit_rows(served, "PANEL stop")
    assert (stop["who"], stop["role"], stop["status"]) == ("vic", "viewer", 200)


def test_a_click_long_after_the_page_opened_still_runs(served, monkeypatch):
    """The ticket is fresh only as the socket opens; a click an hour later is the same
    browser, still connected (its relay has not revoked the ticket)."""
    sent = len(served.link.sent)

    later = time.time() + 3600
    click_panel(
        served.ws_url("/view", OPERATOR),
        [("Reset", "reset: ok")],
        before_clicks=lambda: monkeypatch.setattr(served.view.tickets, "clock", lambda: later),
    )
    assert served.link.sent[sent:] == ["reset"]


def test_a_browser_on_the_loopback_port_itself_is_local(served):
    """No ticket: viser's own port, reachable from this computer only (as before the view had
    its process): the engineer's panel, audited as `local`."""
    sent = len(served.link.sent)

    click_panel(f"ws://127.0.0.1:{served.view.port}/", [("Calibrate", "calibrate: ")])
    assert served.link.sent[sent:] == ["calibrate"]
    (row, *_) = audit_rows(served, "PANEL calibrate")
    assert (row["who"], row["role"], row["client"]) == ("local", "engineer", "loopback")


def test_a_forged_or_revoked_ticket_runs_nothing(served):
    async def go():
        view = served.view
        forged = {"t": "command", "id": 1, "name": "start", "ticket": "eyJrIjoiZSJ9.AAAA"}
        await view._command(forged)
        ticket = view.tickets.issue("standalone", "", Role.ENGINEER, "eve", "10.0.0.9")
        view.tickets.revoke(ticket)  # the browser's relay closed
        await view._command({"t": "command", "id": 2, "name": "start", "ticket": ticket})

    sent = len(served.link.sent)
    asyncio.run_coroutine_threadsafe(go(), _loop(served)).result(10)
    assert served.link.sent[sent:] == []  # both had the smallest role: start refused
    rows = audit_rows(served, "PANEL start")[:2]
    assert [(r["who"], r["role"], r["status"]) for r in rows] == [("-", "viewer", 403)] * 2


def _loop(served) -> asyncio.AbstractEventLoop:
    return served.view._tasks[0].get_loop()  # the server's event loop


# ---- the camera ---------------------------------------------------------------------------
def test_the_camera_preset_crosses_with_its_reply(served):
    key = "procview0123"

    async def go():
        url = served.ws_url(f"/view/embed/{key}", VIEWER)
        async with websockets.connect(url, subprotocols=[PROTOCOL], max_size=None) as ws:
            await ws.send(msgspec.msgpack.encode(CAMERA))
            await _until(ws, lambda ms: len(ms) > 5)
            headers = {"Authorization": f"Bearer {VIEWER}"}
            api = f"http://127.0.0.1:{served.port}/api/v1/view/camera"
            async with httpx.AsyncClient(headers=headers) as c:
                r = await c.post(api, json={"client": key, "preset": "close_up"})
                assert r.status_code == 200 and r.json() == {"preset": "close_up", "clients": 1}
                r = await c.post(api, json={"client": "nobody012345", "preset": "overview"})
                assert r.status_code == 404

    asyncio.run(go())


# ---- restart and exit ---------------------------------------------------------------------
def test_a_killed_view_is_restarted(served):
    view = served.view
    pid, starts = view.health()["pid"], view.starts
    os.kill(pid, signal.SIGKILL)
    assert wait_for(lambda: view.starts == starts + 1 and view.ready, timeout=90)
    assert view.health()["pid"] != pid and view.last_exit == -signal.SIGKILL
    headers = {"Authorization": f"Bearer {VIEWER}"}
    r = httpx.get(f"http://127.0.0.1:{served.port}/view/", headers=headers)
    assert r.status_code == 200 and '<div id="root">' in r.text
    test_telemetry_reaches_the_view(served)  # the new process gets the telemetry


def test_the_view_answers_503_while_it_is_down(served, monkeypatch):
    monkeypatch.setattr(served.view, "ready", False)
    headers = {"Authorization": f"Bearer {VIEWER}"}
    r = httpx.get(f"http://127.0.0.1:{served.port}/view/", headers=headers)
    assert r.status_code == 503 and "starting" in r.json()["detail"]


def test_the_view_process_stops_with_its_server():
    s = Server()
    pid = s.view.health()["pid"]
    s.close()
    assert wait_for(lambda: gone(pid), timeout=10)


def test_the_view_process_exits_when_its_server_dies():
    """Its end of the channel closes (a kill -9 of the server): it stops its view and exits.
    A SIGINT or SIGTERM before that does nothing (the server stops the view)."""
    ours, theirs = socket.socketpair()
    command = [sys.executable, "-m", "server.view_host", "--fd", str(theirs.fileno())]
    proc = subprocess.Popen(
        [*command, "--port", "0"], pass_fds=(theirs.fileno(),), cwd=helpers.REPO
    )
    theirs.close()
    try:
        ours.sendall(encode({"t": "hello", "secret": "00" * 32, "timeout_s": 5}))
        ours.settimeout(60)
        ready = ours.makefile("rb").readline()
        assert b'"ready"' in ready
        for sig in (signal.SIGINT, signal.SIGTERM):  # to the process group: not its end
            proc.send_signal(sig)
            with pytest.raises(subprocess.TimeoutExpired):
                proc.wait(1.0)
        ours.close()  # as when the server is killed
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


def test_a_view_process_without_hello_refuses():
    ours, theirs = socket.socketpair()
    command = [sys.executable, "-m", "server.view_host", "--fd", str(theirs.fileno())]
    proc = subprocess.Popen(
        [*command, "--port", "0"], pass_fds=(theirs.fileno(),), cwd=helpers.REPO,
        stderr=subprocess.PIPE,
    )  # fmt: skip
    theirs.close()
    ours.sendall(encode({"t": "tel", "m": {}}))
    assert proc.wait(30) == 2
    assert b"expected hello" in proc.stderr.read()
    ours.close()


def test_status_reports_the_view_process(served):
    headers = {"Authorization": f"Bearer {VIEWER}"}
    r = httpx.get(f"http://127.0.0.1:{served.port}/api/v1/status", headers=headers)
    view = r.json()["view"]
    assert r.status_code == 200 and view["ready"] is True
    assert view["pid"] == served.view.process.pid and view["port"] == served.view.port


def test_a_view_that_cannot_start_is_retried_ever_more_slowly(monkeypatch):
    """Its port taken: the process says why and exits; the server keeps serving, says why in
    /status and the 503, and retries after 0.3, 0.6, 1.2 s ... (MAX_RESTART_S at most)."""
    from server.hub import TelemetryHub

    class State:
        commands = type("C", (), {"timeout_s": 1.0})()

    delays: list[float] = []
    real_sleep = asyncio.sleep

    async def sleep(delay, *args, **kwargs):
        if delay >= 0.25:  # the supervisor's waits (this test polls at 0.02 s)
            delays.append(delay)
        return await real_sleep(delay, *args, **kwargs)

    monkeypatch.setattr(asyncio, "sleep", sleep)
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]

    async def go() -> ViewProcess:
        view = ViewProcess(State(), TelemetryHub(), port, restart_s=0.3)
        assert await view.start(timeout_s=60) is False
        assert "taken" in view.health()["last_error"] and not view.ready
        end = time.monotonic() + 120
        while len(delays) < 3 and time.monotonic() < end:
            await real_sleep(0.02)
        await view.aclose()
        return view

    try:
        view = asyncio.run(go())
    finally:
        taken.close()
    assert delays[:3] == pytest.approx([0.3, 0.6, 1.2]), delays
    assert view.starts >= 3 and view.last_exit == 1 and gone(view.health()["pid"])
