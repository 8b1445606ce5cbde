"""The error answers that more than one place gives: the app's exception handlers (every
route), server.auth, and the stop's fast path in front of the routing (server/fast_stop.py),
which must answer exactly as the route would (tests/test_fast_stop.py compares them)."""

from __future__ import annotations

from typing import Any

from starlette.responses import JSONResponse

from server.commands import ControllerRefused, ControllerUnreachable

SCOPE_FAILURE = "pipebolt.auth_failure"  # "missing" | "wrong", left by server.auth
BEARER_CHALLENGE = {"WWW-Authenticate": "Bearer"}


def unauthorized_detail(scope: dict[str, Any]) -> str:
    """The 401's detail for the failure server.auth left in the request's scope."""
    wrong = scope.get(SCOPE_FAILURE, "missing") != "missing"
    return "missing or wrong bearer token" if wrong else "missing bearer token"


def unauthorized(scope: dict[str, Any]) -> JSONResponse:
    """401 with `WWW-Authenticate: Bearer` (as starlette's HTTPException handler writes it)."""
    return JSONResponse({"detail": unauthorized_detail(scope)}, 401, headers=BEARER_CHALLENGE)


def unreachable(exc: ControllerUnreachable) -> JSONResponse:
    """503: the controller cannot be reached, with the reason."""
    return JSONResponse({"detail": f"controller unreachable: {exc.reason}"}, status_code=503)


def refused(exc: ControllerRefused) -> JSONResponse:
    """409/500 carry the reason; 422 has FastAPI's validation shape with the field in loc."""
    if exc.status == 422:
        loc = ["body", exc.field] if exc.field else ["body"]
        body: dict = {"detail": [{"type": "controller", "loc": loc, "msg": exc.error}]}
    else:
        body = {"detail": exc.error}
    return JSONResponse(body, status_code=exc.status)
