"""The 3D view through the API server: viser's HTTP and websocket proxied under ``/view/``.

viser listens on loopback only (server/viser_view.py); a remote station reaches it here, on the
API's port, with the same credential as the rest of the API (server/auth.py, role viewer or
above: 401 without a valid credential, 403 with too small a role).

Pages: ``/view/`` is the standalone view (with its panel), ``/view/embed/<key>/`` the
dashboard's iframe (scene only; ``key`` is the dashboard's random name for its iframe, which
POST /api/v1/view/camera uses). viser's client opens its websocket at the page URL without the
query and the trailing slash (``getDefaultServerFromUrl`` in viser's client/src/App.tsx), so
the sockets are ``/view`` and ``/view/embed/<key>``, with viser's subprotocol
``viser-v<version>``, which is passed on and echoed. A browser cannot put a header on a
websocket and viser drops the page's query from the socket URL, so the socket authenticates
with the ``pipebolt_token`` cookie: a page opened with ``?token=`` sets it (HttpOnly,
SameSite=Strict, Secure under TLS) and redirects to the same page without the token.

Upstream, the proxy opens ``ws://127.0.0.1:<viser port>/pipebolt/<ticket>``; the ticket tells
the view the page kind, key, token name, role and address of that browser, signed
(server/view_clients.py): the view runs in a process of its own (server/view_process.py). Frames are
relayed as they are (binary stays binary); each direction awaits its send before reading the
next frame, so a slow browser slows the read from viser (whose buffer coalesces) instead of
queueing in this process; either side closing closes the other with the same code.
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import re
from typing import Annotated, Any, Literal

import httpx
import websockets
from fastapi import APIRouter, Depends, HTTPException, Request, WebSocket, status
from fastapi.responses import RedirectResponse, Response, StreamingResponse
from pydantic import BaseModel, Field
from starlette.background import BackgroundTask
from websockets.asyncio.client import connect as ws_connect

from server.auth import COOKIE, Identity, Role, identify
from server.deps import responses

REQUIRED_ROLE = Role.VIEWER
KEY_PATTERN = r"^[A-Za-z0-9_-]{8,64}$"
_KEY = re.compile(KEY_PATTERN)
PASSED_RESPONSE_HEADERS = ("content-type", "content-encoding", "content-length", "cache-control")
UPSTREAM_TIMEOUT_S = 10.0
CLOSE_CODES_OK = frozenset({1000, 1001, 1002, 1003, 1007, 1008, 1009, 1010, 1011})

router = APIRouter(tags=["view"])
pages = APIRouter(include_in_schema=False)


def _view(conn: Any) -> Any:
    view = getattr(conn.app.state, "view", None)
    why = _unavailable(view)
    if why is not None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, why)
    return view


def _unavailable(view: Any) -> str | None:
    """Why the 3D view cannot be reached now (503), or None."""
    if view is None:
        return "the 3D view is not running"
    if getattr(view, "ready", True):
        return None
    why = getattr(view, "last_error", None)
    return "the 3D view is (re)starting: try again shortly" + (f" (last: {why})" if why else "")


def _check(conn: Any) -> tuple[int, str] | Identity:
    """The caller, or (status, reason) when refused."""
    identity = identify(conn)
    if identity is None:
        return 401, "missing or wrong token: open this page with ?token=<token> once"
    if identity.role < REQUIRED_ROLE:
        return 403, f"the 3D view needs role {REQUIRED_ROLE.name.lower()} or above"
    return identity


def _client(app: Any) -> httpx.AsyncClient:
    client = getattr(app.state, "view_http", None)
    if client is None:
        client = httpx.AsyncClient(timeout=UPSTREAM_TIMEOUT_S)
        app.state.view_http = client
    return client


async def close(app: Any) -> None:
    """Close the upstream HTTP client (create_app's lifespan calls this)."""
    client = getattr(app.state, "view_http", None)
    if client is not None:
        app.state.view_http = None
        await client.aclose()


# ---- HTTP ---------------------------------------------------------------------------------
@pages.get("/view")
async def view_slash() -> RedirectResponse:
    return RedirectResponse("/view/", status.HTTP_307_TEMPORARY_REDIRECT)


@pages.get("/view/")
async def standalone_page(request: Request) -> Response:
    return await _page(request, "/")


@pages.get("/view/embed/{key}/")
async def embedded_page(request: Request, key: str) -> Response:
    if not _KEY.match(key):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"page key {key!r}: {KEY_PATTERN}")
    return await _page(request, "/")


@pages.get("/view/{path:path}")
async def asset(request: Request, path: str) -> Response:
    return await _page(request, "/" + path)


async def _page(request: Request, upstream_path: str) -> Response:
    checked = _check(request)
    if not isinstance(checked, Identity):
        code, reason = checked
        return Response(reason + "\n", code, media_type="text/plain")
    token = request.query_params.get("token")
    if token is not None:  # keep the token out of the address bar: a cookie, and back
        query = "&".join(f"{k}={v}" for k, v in request.query_params.multi_items() if k != "token")
        redirect = RedirectResponse(
            request.url.path + (f"?{query}" if query else ""), status.HTTP_303_SEE_OTHER
        )
        redirect.set_cookie(
            COOKIE,
            token,
            httponly=True,
            samesite="strict",
            secure=request.url.scheme == "https",
            path="/",
        )
        return redirect
    view = _view(request)
    headers = {"accept-encoding": request.headers.get("accept-encoding", "identity")}
    upstream = _client(request.app).build_request(
        "GET", f"http://127.0.0.1:{view.port}{upstream_path}", headers=headers
    )
    try:
        response = await _client(request.app).send(upstream, stream=True)
    except httpx.HTTPError as exc:
        return Response(f"3D view unreachable: {exc}\n", 502, media_type="text/plain")
    passed = {k: v for k, v in response.headers.items() if k.lower() in PASSED_RESPONSE_HEADERS}
    return StreamingResponse(
        response.aiter_raw(),
        response.status_code,
        headers=passed,
        background=BackgroundTask(response.aclose),
    )


# ---- websocket ----------------------------------------------------------------------------
@pages.websocket("/view")
async def standalone_socket(ws: WebSocket) -> None:
    await _relay(ws, "standalone", "")


@pages.websocket("/view/embed/{key}")
async def embedded_socket(ws: WebSocket, key: str) -> None:
    await _relay(ws, "embedded", key if _KEY.match(key) else "")


async def _relay(ws: WebSocket, kind: str, key: str) -> None:
    checked = _check(ws)
    if not isinstance(checked, Identity):
        code, reason = checked
        await ws.send_denial_response(Response(reason + "\n", code, media_type="text/plain"))
        return
    view = getattr(ws.app.state, "view", None)
    why = _unavailable(view)
    if why is not None:
        await ws.send_denial_response(Response(why + "\n", 503))
        return
    address = ws.client.host if ws.client is not None else ""
    ticket = view.tickets.issue(kind, key, checked.role, checked.name, address)
    try:
        protocols = ws.scope.get("subprotocols") or []
        try:
            upstream = await ws_connect(
                f"ws://127.0.0.1:{view.port}/pipebolt/{ticket}",
                subprotocols=protocols or None,
                max_size=None,
                compression=None,
                open_timeout=UPSTREAM_TIMEOUT_S,
            )
        except (OSError, websockets.exceptions.WebSocketException, TimeoutError) as exc:
            await ws.send_denial_response(Response(f"3D view unreachable: {exc}\n", 502))
            return
        async with upstream:
            await ws.accept(subprotocol=upstream.subprotocol)
            await _both_ways(ws, upstream)
    finally:
        view.tickets.revoke(ticket)


async def _both_ways(ws: WebSocket, upstream: Any) -> None:
    async def to_viser() -> None:
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                await upstream.close(_code(message.get("code")))
                return
            data = message.get("bytes")
            await upstream.send(data if data is not None else message.get("text", ""))

    async def to_browser() -> None:
        try:
            async for frame in upstream:
                if isinstance(frame, bytes):
                    await ws.send_bytes(frame)
                else:
                    await ws.send_text(frame)
        except websockets.exceptions.ConnectionClosed:
            pass
        with contextlib.suppress(Exception):
            await ws.close(_code(upstream.close_code), upstream.close_reason or "")

    tasks = [asyncio.ensure_future(to_viser()), asyncio.ensure_future(to_browser())]
    done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    for task in pending:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task
    with contextlib.suppress(Exception):
        await upstream.close()
    with contextlib.suppress(Exception):
        await ws.close()
    for task in done:
        with contextlib.suppress(Exception):
            task.result()


def _code(code: int | None) -> int:
    return code if code in CLOSE_CODES_OK or (code and 3000 <= code < 5000) else 1000


# ---- camera presets from the dashboard ------------------------------------------------------
class CameraPick(BaseModel):
    client: str = Field(pattern=KEY_PATTERN, description="the embedded page's key")
    preset: Literal["auto", "overview", "close_up"]


class CameraPicked(BaseModel):
    preset: str
    clients: int = Field(description="how many connected views took it")


def _viewer(request: Request) -> Identity:
    checked = _check(request)
    if not isinstance(checked, Identity):
        code, reason = checked
        raise HTTPException(code, reason, headers={"WWW-Authenticate": "Bearer"})
    return checked


@router.post(
    "/view/camera",
    summary="Pick the camera preset of an embedded 3D view",
    response_model=CameraPicked,
    responses={**responses(400, 401, 403), 404: {"description": "no 3D view open with that key"}},
)
async def pick_camera(
    body: CameraPick, request: Request, _: Annotated[Identity, Depends(_viewer)]
) -> CameraPicked:
    """ "auto" (close-up from contact until retract), "overview" or "close_up" (follows the bolt
    tip), for the 3D views opened at /view/embed/<client>/. Viewer role or above."""
    view = getattr(request.app.state, "view", None)
    n = view.pick_camera(None, body.preset, key=body.client) if view is not None else 0
    if inspect.isawaitable(n):  # the view's own process (server/view_process.py) answers
        n = await n
    if n == 0:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no 3D view open with key {body.client}")
    return CameraPicked(preset=body.preset, clients=n)
