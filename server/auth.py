"""Who is calling: roles and `identify` (the minimal version the view branch needs).

The auth branch owns this module (named tokens, roles, audit); this version only knows today's
single server token (``PIPEBOLT_TOKEN``), which is an engineer token. A credential is read from
the ``Authorization: Bearer`` header; for GET/HEAD requests and websockets also from the
``?token=`` query parameter and the ``pipebolt_token`` cookie (never for mutating requests, so
that a cookie cannot be used for cross-site request forgery).
"""

from __future__ import annotations

import dataclasses
import enum
import secrets

from fastapi import Depends, HTTPException, status
from fastapi.requests import HTTPConnection

COOKIE = "pipebolt_token"
READ_METHODS = ("GET", "HEAD")


class Role(enum.IntEnum):
    VIEWER = 1
    OPERATOR = 2
    ENGINEER = 3


@dataclasses.dataclass(frozen=True)
class Identity:
    name: str
    role: Role


def _credential(conn: HTTPConnection) -> str | None:
    header = conn.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    if conn.scope["type"] == "websocket" or conn.scope.get("method") in READ_METHODS:
        return conn.query_params.get("token") or conn.cookies.get(COOKIE)
    return None


def identify(conn: HTTPConnection) -> Identity | None:
    """The caller's identity, or None when the credential is missing or wrong."""
    token = _credential(conn)
    settings = conn.app.state.settings
    expected = settings.token.get_secret_value() if settings.token else ""
    if not (token and expected) or not secrets.compare_digest(token.encode(), expected.encode()):
        return None
    identity = Identity("token", Role.ENGINEER)
    renew = getattr(conn.app.state, "renew_lease", None)
    if renew is not None:
        renew(identity)
    return identity


def require(role: Role):
    """A dependency: 401 without a valid credential, 403 when its role is below `role`."""

    def check(conn: HTTPConnection) -> Identity:
        identity = identify(conn)
        if identity is None:
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED,
                detail="missing or wrong token",
                headers={"WWW-Authenticate": "Bearer"},
            )
        if identity.role < role:
            raise HTTPException(
                status.HTTP_403_FORBIDDEN,
                detail=f"needs role {role.name.lower()}, token has {identity.role.name.lower()}",
            )
        return identity

    return check


Viewer = [Depends(require(Role.VIEWER))]
Operator = [Depends(require(Role.OPERATOR))]
Engineer = [Depends(require(Role.ENGINEER))]
AnyRole = Viewer
