"""The 3D view through the API server's /view/: auth (401/403/200), the page, the websocket
relayed both ways (viser's subprotocol, binary frames), closing from either side, the embedded
and standalone client kinds, and the camera presets (close-up on contact, picked by hand).

A real uvicorn server (create_app with the real viser view) runs in a thread on a free loopback
port; the controller link is a small stand-in that replays the telemetry the test queues.
A raw websocket client plays the browser (viser.md section 7, level 2): it sends the camera
message a browser sends on connect and decodes viser's frames.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import queue
import threading
import time

import helpers
import httpx
import msgspec
import numpy as np
import pytest
import uvicorn
import viser
import websockets
import zstandard
from helpers import scratch
from viser import _messages as viser_messages

from pipebolt.serve_cmd import free_port
from server import view_proxy
from server.app import create_app
from server.auth import Identity, Role
from server.settings import ServerSettings
from server.view_camera import CLOSE_UP_DISTANCE_M, CLOSE_UP_FOV_DEG, close_up
from server.view_clients import REFUSED, connection_path
from server.viser_view import start_view

TOKEN = "view-proxy-test-token-0123"
PROTOCOL = f"viser-v{viser.__version__}"
TIP = [0.575, 0.001, 0.401]


class QueuedLink:
    """The controller link's interface; telemetry comes from a queue the test fills."""

    def __init__(self) -> None:
        self.connected = False
        self.last_error = None
        self.queue: queue.Queue = queue.Queue()

    async def connect(self) -> None:
        self.connected = True

    async def close(self) -> None:
        self.connected = False

    async def next_message(self) -> dict:
        while True:
            with contextlib.suppress(queue.Empty):
                return self.queue.get_nowait()
            await asyncio.sleep(0.01)

    async def request(self, cmd: str, args: dict | None = None, timeout: float = 5.0) -> dict:
        return {"ok": True, "status": 200, "data": {"state": "idle"}}


def telemetry(phase: str, state: str = "running", tip=TIP, seq: int = 0) -> dict:
    return {
        "type": "telemetry",
        "t": 0.1 * seq,
        "seq": seq,
        "state": state,
        "phase": phase,
        "tool_position": tip,
        "tool_wxyz": [0.7071068, 0.0, 0.7071068, 0.0],
        "wrench": [0.1, 0.0, 5.0, 0.0, 0.0, 0.05],
    }


class Server:
    def __init__(self, **uvicorn_options) -> None:
        self.link = QueuedLink()
        settings = ServerSettings(token=TOKEN, viser_port=0, reconnect_s=0.05, data_dir=scratch())
        self.app = create_app(settings, link=self.link, start_view=start_view)
        self.port = free_port()
        config = uvicorn.Config(
            self.app, host="127.0.0.1", port=self.port, log_level="warning", **uvicorn_options
        )
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        end = time.monotonic() + 60
        while not (self.server.started and getattr(self.app.state, "view", None)):
            if time.monotonic() > end or not self.thread.is_alive():
                raise RuntimeError("the server did not start")
            time.sleep(0.05)
        self.view = self.app.state.view
        self.seq = 0

    def publish(self, phase: str, **kw) -> None:
        self.seq += 1
        self.link.queue.put(telemetry(phase, seq=self.seq, **kw))

    def close(self) -> None:
        self.server.should_exit = True
        self.thread.join(15)


@pytest.fixture(scope="module")
def served():
    s = Server()
    yield s
    s.close()


wait_for = helpers.wait_for


# ---- HTTP ------------------------------------------------------------------------------------
def test_page_needs_a_viewer(served, monkeypatch):
    base = f"http://127.0.0.1:{served.port}"
    with httpx.Client(base_url=base) as c:
        assert c.get("/view/").status_code == 401
        wrong, good = (
            {"Authorization": "Bearer wrong-token-123"},
            {"Authorization": f"Bearer {TOKEN}"},
        )
        assert c.get("/view/", headers=wrong).status_code == 401
        r = c.get("/view/", headers=good)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
        assert '<div id="root">' in r.text  # viser's client page, through the proxy
        direct = httpx.get(f"http://127.0.0.1:{served.view.port}/")
        assert r.content == direct.content
        assert c.get("/view/embed/0123456789ab/", params={"x": 1}).status_code == 401
        assert c.get("/view/nothing.js", headers=good).status_code == 404

        # ?token= once: a cookie, and back to the address without the token
        r = c.get("/view/embed/0123456789ab/", params={"token": TOKEN, "x": "1"})
        assert r.status_code == 303 and r.headers["location"] == "/view/embed/0123456789ab/?x=1"
        cookie = r.headers["set-cookie"].lower()
        assert "pipebolt_token=" in cookie and "httponly" in cookie and "samesite=strict" in cookie
        r = c.get(r.headers["location"])  # the client now sends the cookie
        assert r.status_code == 200 and '<div id="root">' in r.text

    # 403: a valid identity whose role is too small (the minimum is viewer, so raise it here)
    monkeypatch.setattr(view_proxy, "REQUIRED_ROLE", Role.OPERATOR)
    monkeypatch.setattr(view_proxy, "identify", lambda conn: Identity("v", Role.VIEWER))
    assert httpx.get(f"{base}/view/").status_code == 403


def test_gzip_passes_through(served):
    r = httpx.get(
        f"http://127.0.0.1:{served.port}/view/",
        headers={"Authorization": f"Bearer {TOKEN}", "Accept-Encoding": "gzip"},
    )
    assert r.headers["content-encoding"] == "gzip"
    assert int(r.headers["content-length"]) < len(r.content)  # httpx decoded it


# ---- websocket ---------------------------------------------------------------------------------
CAMERA = {
    "type": "ViewerCameraMessage",
    "wxyz": [1.0, 0.0, 0.0, 0.0],
    "position": [1.0, -1.0, 0.8],
    "fov": 0.9,
    "near": 0.01,
    "far": 100.0,
    "image_height": 480,
    "image_width": 640,
    "look_at": [0.4, 0.0, 0.3],
    "up_direction": [0.0, 0.0, 1.0],
}


GUI_ELEMENTS = {
    name
    for name, cls in vars(viser_messages).items()
    if isinstance(cls, type) and issubclass(cls, viser_messages._CreateGuiComponentMessage)
}


def decode(frame: bytes) -> list[dict]:
    """viser's server->client frame: 8 B size, 8 B compressed size, zstd(msgpack), buffers."""
    n, c = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    raw = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + c], max_output_size=n)
    return msgspec.msgpack.decode(raw)["messages"]


PANEL_BUTTONS = ("STOP", "Start", "Calibrate", "Reset")


def buttons(seen: list[dict]) -> list[str]:
    return [m["props"]["label"] for m in seen if m["type"] == "GuiButtonMessage"]


def ws_url(served, path: str, token: str | None = TOKEN) -> str:
    return f"ws://127.0.0.1:{served.port}{path}" + (f"?token={token}" if token else "")


async def _messages_until(ws, pred, timeout=10.0) -> list[dict]:
    seen: list[dict] = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            frame = await asyncio.wait_for(ws.recv(), timeout=0.5)
        except TimeoutError:
            continue
        assert isinstance(frame, bytes)  # binary frames stay binary
        seen += decode(frame)
        if pred(seen):
            return seen
    raise AssertionError(f"not seen in {timeout} s: {sorted({m['type'] for m in seen})}")


def test_socket_refuses_without_credential(served):
    async def go():
        with pytest.raises(websockets.exceptions.InvalidStatus) as e:
            async with websockets.connect(ws_url(served, "/view", None), subprotocols=[PROTOCOL]):
                pass
        assert e.value.response.status_code == 401
        with pytest.raises(websockets.exceptions.InvalidStatus) as e:
            async with websockets.connect(
                ws_url(served, "/view", "wrong-token-123"), subprotocols=[PROTOCOL]
            ):
                pass
        assert e.value.response.status_code == 401

    asyncio.run(go())
    assert served.view.client_list() == []


def test_round_trip_kinds_and_close(served):
    view = served.view

    async def go():
        async with websockets.connect(
            ws_url(served, "/view"), subprotocols=[PROTOCOL], max_size=None
        ) as ws:
            assert ws.subprotocol == PROTOCOL  # echoed through the proxy
            await ws.send(msgspec.msgpack.encode(CAMERA))  # a browser's first message
            # standalone: its own panel, with every button (an engineer's token)
            await _messages_until(ws, lambda ms: set(PANEL_BUTTONS) <= set(buttons(ms)))
            assert wait_for(lambda: len(view.client_list()) == 1)
            (entry,) = view.client_list()
            assert entry.ticket.kind == "standalone" and entry.ticket.role == Role.ENGINEER
            path = connection_path(view.server, entry.client.client_id)
            assert path and path.startswith("/pipebolt/")
            # client -> viser: the camera it sent arrived
            np.testing.assert_allclose(entry.client.camera.position, CAMERA["position"])
            assert "start" in entry.panel.buttons
        # closed by the browser: viser's client is gone, the ticket revoked
        assert wait_for(lambda: view.client_list() == [])
        # the relay's finally revokes it (later): the same ticket now opens a viewer's view only
        assert wait_for(lambda: view.tickets.lookup(path) is REFUSED)

        async with websockets.connect(
            ws_url(served, "/view/embed/abcdef012345"), subprotocols=[PROTOCOL], max_size=None
        ) as ws:
            await ws.send(msgspec.msgpack.encode(CAMERA))
            await _messages_until(ws, lambda ms: any(m["type"] == "FrameMessage" for m in ms))
            assert wait_for(lambda: len(view.client_list()) == 1)
            (entry,) = view.client_list()
            assert entry.ticket.kind == "embedded" and entry.ticket.key == "abcdef012345"
            assert entry.panel is None
            # closed by viser: the browser's socket closes too
            view.server._websock_server.disconnect_all_clients()
            with pytest.raises(websockets.exceptions.ConnectionClosed):
                for _ in range(1000):
                    await asyncio.wait_for(ws.recv(), timeout=5.0)
        assert wait_for(lambda: view.client_list() == [])

    asyncio.run(go())


def test_embedded_page_shows_no_panel(served):
    async def go():
        async with websockets.connect(
            ws_url(served, "/view/embed/abcdef999999"), subprotocols=[PROTOCOL], max_size=None
        ) as ws:
            await ws.send(msgspec.msgpack.encode(CAMERA))
            served.publish("approach")
            seen = await _messages_until(
                ws, lambda ms: any(m["type"] == "SetCameraFovMessage" for m in ms)
            )
            await asyncio.sleep(1.0)  # a few more ticks
            with contextlib.suppress(TimeoutError):
                while True:
                    seen += decode(await asyncio.wait_for(ws.recv(), timeout=0.3))
            kinds = {m["type"] for m in seen}
            assert "FrameMessage" in kinds and "ArrowMessage" in kinds  # the scene
            assert not kinds & GUI_ELEMENTS, kinds & GUI_ELEMENTS  # and no GUI element at all

    asyncio.run(go())


def camera_messages(seen: list[dict]) -> dict:
    out: dict = {}
    for m in seen:
        if m["type"] in ("SetCameraPositionMessage", "SetCameraLookAtMessage"):
            out[m["type"]] = np.array(m["position"] if "position" in m else m["look_at"])
        elif m["type"] == "SetCameraFovMessage":
            out["fov"] = m["fov"]
    return out


def test_camera_close_up_on_contact_and_by_hand(served):
    """The client's camera moves to the close-up when the phase becomes contact, follows the tip,
    and a preset picked by hand (POST /api/v1/view/camera) holds until the next run."""
    api = f"http://127.0.0.1:{served.port}/api/v1/view/camera"
    key = "camera0test01"
    auth = {"Authorization": f"Bearer {TOKEN}"}

    async def go():
        async with websockets.connect(
            ws_url(served, f"/view/embed/{key}"), subprotocols=[PROTOCOL], max_size=None
        ) as ws:
            await ws.send(msgspec.msgpack.encode(CAMERA))
            assert await asyncio.to_thread(wait_for, lambda: len(served.view.client_list()) == 1)
            served.publish("approach", tip=[0.5, 0.0, 0.45])
            seen = await _messages_until(ws, lambda ms: "fov" in camera_messages(ms))
            assert camera_messages(seen)["fov"] == pytest.approx(math.radians(50.0))  # overview

            served.publish("contact")
            seen = await _messages_until(
                ws, lambda ms: camera_messages(ms).get("fov", 9.0) < math.radians(40)
            )
            cam = camera_messages(seen)
            want = close_up(TIP, served.view.hole_normal)
            assert cam["fov"] == pytest.approx(math.radians(CLOSE_UP_FOV_DEG))
            np.testing.assert_allclose(cam["SetCameraLookAtMessage"], TIP, atol=1e-6)
            np.testing.assert_allclose(cam["SetCameraPositionMessage"], want.position, atol=1e-6)
            assert np.linalg.norm(want.position - np.array(TIP)) == pytest.approx(
                CLOSE_UP_DISTANCE_M
            )

            # it follows the tip: 2 mm along the spiral moves the camera by the same 2 mm
            moved = [TIP[0], TIP[1] + 2e-3, TIP[2]]
            served.publish("search", tip=moved)
            seen = await _messages_until(
                ws, lambda ms: "SetCameraPositionMessage" in camera_messages(ms)
            )
            np.testing.assert_allclose(
                camera_messages(seen)["SetCameraPositionMessage"] - want.position,
                [0, 2e-3, 0],
                atol=1e-6,
            )

            # picked by hand: overview, and a later contact phase does not override it
            r = await asyncio.to_thread(
                httpx.post, api, json={"client": key, "preset": "overview"}, headers=auth
            )
            assert r.status_code == 200 and r.json() == {"preset": "overview", "clients": 1}
            served.publish("search", tip=moved)
            seen = await _messages_until(ws, lambda ms: camera_messages(ms).get("fov", 0) > 0.8)
            served.publish("screw_in", tip=moved)
            await asyncio.sleep(0.5)
            with contextlib.suppress(TimeoutError):
                while True:
                    seen = decode(await asyncio.wait_for(ws.recv(), timeout=0.3))
                    assert "fov" not in camera_messages(seen)

    asyncio.run(go())
    r = httpx.post(api, json={"client": key, "preset": "overview"})
    assert r.status_code == 401  # a mutating request: the Bearer header only
    r = httpx.post(api, json={"client": "nobody-here-0", "preset": "auto"}, headers=auth)
    assert r.status_code == 404
    r = httpx.post(api, json={"client": key, "preset": "sideways"}, headers=auth)
    assert r.status_code == 422


def test_viser_binds_loopback_only():
    with pytest.raises(ValueError, match="loopback"):
        start_view("0.0.0.0", 0, lambda cb: None, object())
