"""`pipebolt ...` with the web server's side of POST /api/v1/stop time-stamped, for
bench/bench_stop_latency.py (bench only: these patches are not part of the server).

    python bench/stop_trace.py serve --api-port ... (any pipebolt command line)

Each response to a POST .../stop carries a header `x-stop-trace` with a JSON object of
CLOCK_MONOTONIC times [s] taken in the server process:
  rx        the request's first bytes read from the socket (uvicorn's protocol)
  asgi      the ASGI application called with its scope (after the HTTP parse)
  link_req  LinkClient.request("stop") entered (after routing and the dependencies)
  link_sent its frame handed to the socket (websockets' send returned)
  link_rep  the controller's reply read
The controller's side is in the reply's data (received_monotonic, requested_monotonic,
applied_monotonic); the client's in the bench. Same clock in all three processes.
STOP_TRACE_OLD=1 in the environment selects the path as it was before server/fast_stop.py.
"""

from __future__ import annotations

import contextvars
import json
import os
import sys
import time

sys.path.insert(0, os.getcwd())  # the checkout under test (the bench runs it as cwd)

STOP = b"POST /api/v1/stop"
_trace: contextvars.ContextVar[dict | None] = contextvars.ContextVar("stop_trace", default=None)
_last_rx = [0.0]


def _patch_rx(cls) -> None:
    original = cls.data_received

    def data_received(self, data: bytes) -> None:
        if data.startswith(STOP):
            _last_rx[0] = time.monotonic()
        original(self, data)

    cls.data_received = data_received


def _patch_asgi() -> None:
    from uvicorn.middleware.proxy_headers import ProxyHeadersMiddleware

    original = ProxyHeadersMiddleware.__call__

    async def call(self, scope, receive, send):
        if (
            scope["type"] != "http"
            or scope["method"] != "POST"
            or scope["path"] != STOP[5:].decode()
        ):
            return await original(self, scope, receive, send)
        trace = {"rx": _last_rx[0], "asgi": time.monotonic()}
        _trace.set(trace)

        async def traced_send(message):
            if message["type"] == "http.response.start":
                headers = [
                    *message.get("headers", []),
                    (b"x-stop-trace", json.dumps(trace).encode()),
                ]
                message = {**message, "headers": headers}
            await send(message)

        return await original(self, scope, receive, traced_send)

    ProxyHeadersMiddleware.__call__ = call


def _patch_link() -> None:
    from websockets.asyncio.client import ClientConnection

    from pipebolt.link import LinkClient

    request, send = LinkClient.request, ClientConnection.send

    async def traced_request(self, cmd, args=None, timeout=5.0):
        trace = _trace.get()
        if trace is not None and cmd == "stop":
            trace["link_req"] = time.monotonic()
        reply = await request(self, cmd, args, timeout)
        if trace is not None and cmd == "stop":
            trace["link_rep"] = time.monotonic()
        return reply

    async def traced_send(self, message, text=None):
        await send(self, message, text)
        trace = _trace.get()
        if trace is not None and "link_req" in trace and "link_sent" not in trace:
            trace["link_sent"] = time.monotonic()

    LinkClient.request, ClientConnection.send = traced_request, traced_send


def _select_path() -> None:
    """STOP_TRACE_OLD=1: the web server as before server.fast_stop (the FastAPI route alone,
    the default 5 ms switch interval, normal priority; the controller is as committed)."""
    if os.environ.get("STOP_TRACE_OLD") != "1":
        return
    import server.app

    class Passthrough:
        def __init__(self, app, **_):
            self.app = app

        async def __call__(self, scope, receive, send):
            await self.app(scope, receive, send)

    server.app.FastStop = Passthrough
    server.app.SWITCH_INTERVAL_S = sys.getswitchinterval()
    server.app.raise_thread_nice = lambda: "normal"  # the controller's link thread keeps it
    server.app.raise_thread_fifo = lambda *_: "normal"


def install() -> None:
    from uvicorn.protocols.http.h11_impl import H11Protocol

    _patch_rx(H11Protocol)
    try:
        from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

        _patch_rx(HttpToolsProtocol)
    except ImportError:  # httptools not installed
        pass
    _patch_asgi()
    _patch_link()
    _select_path()


if __name__ == "__main__":
    install()
    from pipebolt.cli import main

    sys.exit(main(sys.argv[1:]))
