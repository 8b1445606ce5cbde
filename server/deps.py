"""Dependencies of the routes, as short Annotated aliases; who may call a route is server.auth.
Everything comes from app.state, which create_app fills; tests swap parts with
app.dependency_overrides.

They are `async def` although they only read app.state: FastAPI runs a plain `def` dependency
in its thread pool, a hop to a worker thread and back for every request (bench/bench_load.py
measures the server's CPU per request)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends
from fastapi.requests import HTTPConnection
from starlette.concurrency import run_in_threadpool

from server.commands import Commands
from server.hub import TelemetryHub
from server.schemas import Detail, ForbiddenBody
from server.settings import ServerSettings


async def get_settings(conn: HTTPConnection) -> ServerSettings:
    return conn.app.state.settings


async def get_commands(conn: HTTPConnection) -> Commands:
    return conn.app.state.commands


async def get_hub(conn: HTTPConnection) -> TelemetryHub:
    return conn.app.state.hub


async def get_runstore(conn: HTTPConnection) -> Any:
    opener = conn.app.state.open_runstore
    if getattr(opener, "is_open", False):
        return opener()
    return await run_in_threadpool(opener)  # the first use opens SQLite (it may wait for a lock)


SettingsDep = Annotated[ServerSettings, Depends(get_settings)]
CommandsDep = Annotated[Commands, Depends(get_commands)]
HubDep = Annotated[TelemetryHub, Depends(get_hub)]
RunStoreDep = Annotated[Any, Depends(get_runstore)]
ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"description": "the body could not be read as JSON text (e.g. not UTF-8)"},
    401: {"description": "missing or wrong credential (header WWW-Authenticate: Bearer)"},
    403: {"description": "the token's role is below the one this route needs"},
    409: {"description": "the controller refuses in its current state (reason in detail)"},
    503: {"description": "controller unreachable: <reason>"},
}


def responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses=` for these error codes."""
    return {c: {**ERRORS[c], "model": ForbiddenBody if c == 403 else Detail} for c in codes}
