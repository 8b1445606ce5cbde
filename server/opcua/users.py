"""Who an OPC UA session is: its user name and password are a pipebolt token's name and the
token itself (server/credentials.py), so the OPC UA users are the REST API's, with their roles.

- `TokenUserManager.get_user` (asyncua calls it at ActivateSession): the password must verify
  as a token whose name is the user name; anonymous only with `anonymous_viewer` (read-only: no
  method). Sessions on a channel without security are refused whatever the token (a password in
  clear, a message anyone could alter): only Sign or SignAndEncrypt channels carry sessions.
- `CallerRuleset.check_validity` (asyncua calls it before every request of a session, on the
  connection's own task): asyncua's simple role rules, and it leaves the session's user in
  `CALLER`, a ContextVar of that task, where the methods read who is calling. Every request of
  an authenticated session also renews the operator-link lease, as every authenticated REST
  request does (docs/link-protocol.md).
"""

from __future__ import annotations

import asyncio
import contextvars
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from asyncua import ua
from asyncua.crypto.permission_rules import SimpleRoleRuleset, User, UserRole

from server.credentials import Credentials, Identity

log = logging.getLogger("pipebolt.opcua")
ANONYMOUS = "anonymous"
WRITE = ua.NodeId(ua.ObjectIds.WriteRequest_Encoding_DefaultBinary)


@dataclass
class PipeboltUser(User):
    """asyncua's User with the pipebolt identity (None: anonymous, read-only)."""

    identity: Identity | None = None


CALLER: contextvars.ContextVar[PipeboltUser | None] = contextvars.ContextVar(
    "pipebolt_opcua_caller", default=None
)


def current_connection() -> Any:
    """The asyncua connection (OPCUAProtocol) whose task is running, or None.

    asyncua runs each connection's requests on one task of its own
    (`OPCUAProtocol._process_received_message_loop`) and hands the user manager and the
    methods neither the channel nor the peer; the task's coroutine has them.
    tests/test_opcua.py checks that a session on an insecure channel is refused, which needs
    this to work (it fails closed)."""
    task = asyncio.current_task()
    frame = getattr(task.get_coro(), "cr_frame", None) if task is not None else None
    protocol = frame.f_locals.get("self") if frame is not None else None
    return protocol if hasattr(protocol, "processor") else None


def channel_mode() -> ua.MessageSecurityMode | None:
    conn = current_connection()
    try:
        return conn.processor._connection.security_policy.Mode
    except AttributeError:
        return None


def peer() -> str:
    conn = current_connection()
    name = getattr(conn, "peer_name", None)
    return str(name[0]) if isinstance(name, tuple) and name else "-"


SECURE_MODES = (ua.MessageSecurityMode.Sign, ua.MessageSecurityMode.SignAndEncrypt)


class TokenUserManager:
    def __init__(self, credentials: Credentials, anonymous_viewer: bool = False) -> None:
        self.credentials = credentials
        self.anonymous_viewer = anonymous_viewer

    def get_user(
        self,
        iserver: Any,
        username: str | None = None,
        password: str | None = None,
        certificate: Any = None,
    ) -> PipeboltUser | None:
        """The session's user, or None (asyncua answers BadUserAccessDenied)."""
        if channel_mode() not in SECURE_MODES:
            log.warning("OPC UA session from %s refused: channel without security", peer())
            return None
        if username is None and password is None:  # anonymous (certificate: the channel's)
            if not self.anonymous_viewer:
                return None
            return PipeboltUser(role=UserRole.User, name=ANONYMOUS, identity=None)
        if not username or not password:
            return None
        who = self.credentials.verify(password)  # one KDF the first time, cached after
        if who is None or who.name != username:
            log.warning("OPC UA login of %r from %s refused: wrong user or token", username, peer())
            return None
        return PipeboltUser(role=UserRole.User, name=who.name, identity=who)


class CallerRuleset(SimpleRoleRuleset):
    """asyncua's rules (reads, browse, subscriptions, calls for users; nothing for anonymous
    asyncua users, which ours never are) less Write, plus: the caller into CALLER, the lease
    renewed."""

    def __init__(self, renew: Callable[[Identity], None] | None = None) -> None:
        super().__init__()
        self.renew = renew

    def check_validity(self, user: Any, action_type_id: Any, body: Any) -> bool:
        CALLER.set(user if isinstance(user, PipeboltUser) else None)
        identity = getattr(user, "identity", None)
        if identity is not None and self.renew is not None:
            self.renew(identity)
        if action_type_id == WRITE:  # nothing in pipebolt's address space is written by clients
            return False
        return super().check_validity(user, action_type_id, body)
