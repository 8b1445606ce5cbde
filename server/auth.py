"""Who is calling, and may they: roles on every route.

A request names its token with `Authorization: Bearer <token>`. GET/HEAD requests and
websockets may also carry it as the `?token=` query parameter or the `pipebolt_token` cookie
(set by POST /api/v1/session, for the 3D view's iframe and the telemetry websocket, which
cannot send a header); a mutating request never is authenticated by the cookie, so another
site cannot make a browser start the arm (no CSRF through the cookie).

Dependencies, as lists for `APIRouter(dependencies=...)` / `@router.get(..., dependencies=...)`:
    Viewer    reads: at least viewer (anyone when settings.protect_reads is off)
    AnyRole   any valid token, whatever the settings (stop)
    Operator  start, calibrate, reset
    Engineer  gains, configuration, the audit log
A missing or wrong credential is a 401 with `WWW-Authenticate: Bearer`; a role below the one
needed is a 403 whose body names both (websockets: close code 1008 with the reason).
"""

from __future__ import annotations

from typing import Annotated, Any
from urllib.parse import urlsplit

from fastapi import Depends, WebSocketException
from fastapi.requests import HTTPConnection
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException
from starlette.status import WS_1008_POLICY_VIOLATION

from pipebolt.tokens_file import Role
from server.answers import BEARER_CHALLENGE, SCOPE_FAILURE, unauthorized_detail
from server.credentials import Credentials, Identity

__all__ = ["AnyRole", "Engineer", "Identity", "Operator", "Role", "Viewer", "identify"]

COOKIE = "pipebolt_token"
COOKIE_METHODS = ("GET", "HEAD")
SCOPE_IDENTITY = "pipebolt.identity"  # what the audit middleware reads back
# only for the OpenAPI document (the Authorize button of /docs); identify() reads the header
_bearer = HTTPBearer(
    auto_error=False, description="a token of tokens.json (pipebolt token add) or PIPEBOLT_TOKEN"
)
BearerDoc = Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]


class ForbiddenError(Exception):
    """A valid token whose role is too small (403)."""

    def __init__(self, needed: Role, who: Identity) -> None:
        self.needed, self.who = needed, who
        super().__init__(f"needs the {needed.label} role; token {who.name!r} has {who.role.label}")


def credentials(conn: HTTPConnection) -> Credentials:
    return conn.app.state.credentials


def presented_token(conn: HTTPConnection) -> str | None:
    """The token a request carries: the Bearer header; for GET/HEAD and websockets also
    ?token= and the cookie."""
    scheme, _, value = conn.headers.get("authorization", "").partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    websocket = conn.scope["type"] == "websocket"
    if not websocket and conn.scope.get("method") not in COOKIE_METHODS:
        return None
    if conn.query_params.get("token"):
        return conn.query_params["token"]
    if websocket and not _same_origin(conn):
        return None  # a page of another site opening our websocket with the browser's cookie
    return conn.cookies.get(COOKIE) or None


def _same_origin(conn: HTTPConnection) -> bool:
    """No Origin header (not a browser), or one naming this host."""
    origin = conn.headers.get("origin")
    return origin is None or urlsplit(origin).netloc == conn.headers.get("host")


def identify(conn: HTTPConnection) -> Identity | None:
    """The caller's identity, or None (no credential, or a wrong one). May pay the KDF once
    for a token not seen before; the dependencies below do that in a worker thread."""
    token = presented_token(conn)
    who = None if token is None else credentials(conn).verify(token)
    return _identified(conn, token, who)


async def identify_async(conn: HTTPConnection) -> Identity | None:
    """identify() without blocking the event loop: cached tokens answer at once."""
    token = presented_token(conn)
    who = None
    if token is not None:
        known, who = credentials(conn).lookup_cached(token)
        if not known:
            who = await run_in_threadpool(credentials(conn).verify, token)
    return _identified(conn, token, who)


def _identified(conn: HTTPConnection, token: str | None, who: Identity | None) -> Identity | None:
    conn.scope[SCOPE_IDENTITY] = who
    if who is None:
        conn.scope[SCOPE_FAILURE] = "missing" if token is None else "wrong"
        return None
    renew = getattr(conn.app.state, "renew_lease", None)
    if renew is not None:
        renew(who)
    return who


def _unauthorized(conn: HTTPConnection) -> Exception:
    text = unauthorized_detail(conn.scope)
    if conn.scope["type"] == "websocket":
        return WebSocketException(WS_1008_POLICY_VIOLATION, text)
    return HTTPException(401, detail=text, headers=BEARER_CHALLENGE)


def require(role: Role, *, open_reads: bool = False):
    """A dependency: 401/403 unless the caller has at least `role`. open_reads: anyone may
    pass while settings.protect_reads is off (a wrong token is still a 401)."""

    async def dependency(conn: HTTPConnection, _: BearerDoc = None) -> Identity | None:
        who = await identify_async(conn)
        if who is None:
            anonymous = conn.scope.get(SCOPE_FAILURE) == "missing"
            if open_reads and anonymous and not conn.app.state.settings.protect_reads:
                return None
            raise _unauthorized(conn)
        if who.role < role:
            if conn.scope["type"] == "websocket":
                raise WebSocketException(WS_1008_POLICY_VIOLATION, str(ForbiddenError(role, who)))
            raise ForbiddenError(role, who)
        return who

    dependency.required_role = role  # type: ignore[attr-defined]
    dependency.open_reads = open_reads  # type: ignore[attr-defined]
    dependency.__name__ = f"require_{role.label}{'_or_open_reads' if open_reads else ''}"
    return dependency


Viewer = [Depends(require(Role.VIEWER, open_reads=True))]
AnyRole = [Depends(require(Role.VIEWER))]
Operator = [Depends(require(Role.OPERATOR))]
Engineer = [Depends(require(Role.ENGINEER))]


def route_role(route: Any) -> tuple[Role, bool] | None:
    """(role, open_reads) a route's dependencies require, or None for an open route."""
    found: list[tuple[Role, bool]] = []

    def walk(dependant: Any) -> None:
        for d in dependant.dependencies:
            role = getattr(d.call, "required_role", None)
            if role is not None:
                found.append((role, d.call.open_reads))
            walk(d)

    dependant = getattr(route, "dependant", None)
    if dependant is not None:
        walk(dependant)
    return max(found, key=lambda f: (f[0], not f[1])) if found else None


def flat_routes(routes: Any, prefix: str = "") -> Any:
    """(full path, route) of every route, through included routers (FastAPI >= 0.12x keeps an
    included router as one entry holding the original router and its prefix)."""
    for route in routes:
        inner = getattr(route, "original_router", None)
        if inner is not None:
            yield from flat_routes(inner.routes, prefix + route.include_context.prefix)
        else:
            yield prefix + getattr(route, "path", ""), route


def role_table(app: Any) -> list[tuple[str, str, Role, bool]]:
    """(method, path, role, open_reads) of every route that needs a role."""
    rows = []
    for path, route in flat_routes(app.router.routes):
        need = route_role(route)
        if need is None:
            continue
        for method in sorted(getattr(route, "methods", None) or {"WEBSOCKET"}):
            if method != "HEAD":
                rows.append((method, path, *need))
    return rows


def document_roles(app: Any) -> None:
    """Write each route's role into its OpenAPI operation (`x-pipebolt-role` and a line of its
    description), from the dependencies themselves, so the document cannot drift. The 401/403
    responses are declared on the routes (server.deps.responses); tests/test_auth.py checks
    that every route with a role declares them."""
    for _, route in flat_routes(app.router.routes):
        need = route_role(route)
        if need is None or not hasattr(route, "openapi_extra"):
            continue
        role, open_reads = need
        who = f"at least {role.label}" + (" (anyone when reads are open)" if open_reads else "")
        route.openapi_extra = {**(route.openapi_extra or {}), "x-pipebolt-role": role.label}
        route.description = (route.description or "").rstrip() + f"\n\nRole: {who}."
