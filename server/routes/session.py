"""POST/DELETE /session, GET /whoami: who the browser is logged in as.

POST /session, with `Authorization: Bearer <token>`, sets the token as the `pipebolt_token`
cookie (HttpOnly, SameSite=Strict, Path=/, Secure over TLS). Browsers send it with the 3D view's
iframe and the telemetry websocket, which cannot carry a header; the server accepts it only
for GET/HEAD and websockets (server.auth). DELETE /session clears it.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Request, Response

from server.auth import COOKIE, Identity, Role, require, role_table
from server.deps import SettingsDep, responses
from server.schemas import WhoAmI

router = APIRouter(tags=["session"])
COOKIE_MAX_AGE_S = 12 * 3600  # one shift; the dashboard logs in again on load
Caller = Annotated[Identity, Depends(require(Role.VIEWER))]  # any valid token


def _whoami(request: Request, who: Identity, reads_open: bool) -> WhoAmI:
    allowed = [
        f"{method} {path}"
        for method, path, role, open_reads in role_table(request.app)
        if who.role >= role
    ]
    return WhoAmI(name=who.name, role=who.role.label, allowed=allowed, reads_open=reads_open)


@router.post(
    "/session",
    summary="Log the browser in (cookie)",
    response_model=WhoAmI,
    responses=responses(401),
)
async def login(
    request: Request,
    response: Response,
    settings: SettingsDep,
    who: Caller,
) -> WhoAmI:
    """Sets the `pipebolt_token` cookie to the Bearer token of this request; answers as
    GET /whoami does."""
    token = request.headers["authorization"].partition(" ")[2].strip()
    response.set_cookie(
        COOKIE,
        token,
        max_age=COOKIE_MAX_AGE_S,
        path="/",
        httponly=True,
        samesite="strict",
        secure=request.url.scheme == "https",
    )
    return _whoami(request, who, not settings.protect_reads)


@router.delete("/session", summary="Log the browser out", status_code=204)
async def logout(request: Request) -> Response:
    """Clears the cookie. Needs no token."""
    response = Response(status_code=204)
    response.delete_cookie(
        COOKIE, path="/", httponly=True, samesite="strict", secure=request.url.scheme == "https"
    )
    return response


@router.get(
    "/whoami",
    summary="The caller's token name, role and allowed routes",
    response_model=WhoAmI,
    responses=responses(401),
)
async def whoami(request: Request, settings: SettingsDep, who: Caller) -> WhoAmI:
    """`allowed` lists "METHOD /path" of every route this role may call (the dashboard greys
    out the other buttons)."""
    return _whoami(request, who, not settings.protect_reads)
