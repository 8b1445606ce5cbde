"""Dependencies of the routes, as short Annotated aliases. Everything comes from app.state,
which create_app's lifespan fills; tests swap parts with app.dependency_overrides."""

from __future__ import annotations

import secrets
from typing import Annotated, Any

from fastapi import Depends, HTTPException, status
from fastapi.requests import HTTPConnection
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from server.commands import Commands
from server.hub import TelemetryHub
from server.schemas import Detail
from server.settings import ServerSettings

bearer = HTTPBearer(
    auto_error=False,
    description="the server's token (PIPEBOLT_TOKEN, or the one it printed at start)",
)


def get_settings(conn: HTTPConnection) -> ServerSettings:
    return conn.app.state.settings


def get_commands(conn: HTTPConnection) -> Commands:
    return conn.app.state.commands


def get_hub(conn: HTTPConnection) -> TelemetryHub:
    return conn.app.state.hub


def get_runstore(conn: HTTPConnection) -> Any:
    return conn.app.state.open_runstore()


SettingsDep = Annotated[ServerSettings, Depends(get_settings)]
CommandsDep = Annotated[Commands, Depends(get_commands)]
HubDep = Annotated[TelemetryHub, Depends(get_hub)]
RunStoreDep = Annotated[Any, Depends(get_runstore)]
Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]


def token_ok(settings: ServerSettings, token: str | None) -> bool:
    expected = settings.token.get_secret_value() if settings.token else ""
    return bool(expected and token) and secrets.compare_digest(token.encode(), expected.encode())


def require_token(settings: SettingsDep, credentials: Credentials) -> None:
    """401 unless `Authorization: Bearer <token>` carries the server's token."""
    if credentials is None or not token_ok(settings, credentials.credentials):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="missing or wrong bearer token" if credentials else "missing bearer token",
            headers={"WWW-Authenticate": "Bearer"},
        )


def require_read(settings: SettingsDep, credentials: Credentials) -> None:
    """Reads are open unless settings.protect_reads."""
    if settings.protect_reads:
        require_token(settings, credentials)


Authorized = [Depends(require_token)]
Readable = [Depends(require_read)]

ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"description": "the body could not be read as JSON text (e.g. not UTF-8)"},
    401: {"description": "missing or wrong bearer token"},
    409: {"description": "the controller refuses in its current state (reason in detail)"},
    503: {"description": "controller unreachable: <reason>"},
}


def responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses=` for these error codes."""
    return {c: {**ERRORS[c], "model": Detail} for c in codes}
