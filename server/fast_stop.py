"""POST /api/v1/stop before the routing: an ASGI middleware that authenticates the request and
forwards the stop on the controller link first, then answers as the FastAPI route would.

Why: FastAPI's routing (every route, the static mount), its dependency resolution and the
request's body cost a few milliseconds on a busy server (bench/bench_stop_latency.py measures
it stage by stage); a stop must not wait behind them. What it keeps:
- the same authentication as the other mutating routes: one call, server.auth.identify_async,
  which returns who is calling or None (401 with `WWW-Authenticate: Bearer`), records the
  identity for the audit log and renews the operator-link lease; stop needs no more than any
  valid token;
- the same answers as the route in server/routes/control.py, from the same functions: 200
  `Accepted` (control.stopped), 401, 503 when the controller is unreachable, 500 when the
  controller failed (server/answers.py, which the app's exception handlers use);
- the route stays, for the OpenAPI document and for an app without this middleware.
The body is read (and ignored, as the route ignores it) after the stop went out.
"""

from __future__ import annotations

from typing import Any

from starlette.requests import HTTPConnection
from starlette.responses import JSONResponse, Response

from server import answers
from server.auth import identify_async as identify
from server.commands import ControllerRefused, ControllerUnreachable
from server.routes.control import stopped

ASGIApp = Any


class FastStop:
    """ASGI middleware: POST `path` is handled here, everything else goes on to `app`."""

    def __init__(self, app: ASGIApp, path: str) -> None:
        self.app = app
        self.path = path

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope["path"] != self.path or scope["method"] != "POST":
            await self.app(scope, receive, send)
            return
        conn = HTTPConnection(scope)
        response = await stop_response(conn)
        await _drain(receive)
        await response(scope, receive, send)


async def stop_response(conn: HTTPConnection) -> Response:
    """Authenticate, forward the stop, and the response the client gets."""
    if await identify(conn) is None:
        return answers.unauthorized(conn.scope)
    try:
        data = await conn.app.state.commands.stop()
    except ControllerUnreachable as exc:
        return answers.unreachable(exc)
    except ControllerRefused as exc:
        return answers.refused(exc)
    return JSONResponse(stopped(data).model_dump(mode="json"))


async def _drain(receive: Any) -> None:
    """Read the request's body to its end (the stop takes no body)."""
    while True:
        message = await receive()
        if message["type"] != "http.request" or not message.get("more_body", False):
            return
