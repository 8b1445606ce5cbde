"""Which browser is which: tickets the /view/ proxy issues, and the view's record of each client.

The proxy (server/view_proxy.py) authenticates a browser, then opens its upstream websocket to
viser on the path ``/pipebolt/<ticket>``; the ticket names the page kind ("embedded": the
dashboard's iframe, no panel; "standalone": /view/ with its panel), the page's key (the
dashboard addresses its own iframe's camera with it) and the caller's role. A client that
connects to viser's loopback port directly (no ticket) is a local standalone client.

viser 1.1 does not give a ClientHandle its websocket's request path; ``connection_path`` reads it
from the server's live connections (private, pinned by tests/test_view_proxy.py).
"""

from __future__ import annotations

import dataclasses
import secrets
import threading
from typing import Any

import viser

from server.auth import Role
from server.view_camera import ClientCamera

TICKET_PREFIX = "/pipebolt/"
KINDS = ("embedded", "standalone")


@dataclasses.dataclass(frozen=True)
class Ticket:
    kind: str
    key: str
    role: Role
    who: str


class Tickets:
    """Thread-safe ticket registry; a ticket is valid while its proxied connection is open."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._tickets: dict[str, Ticket] = {}

    def issue(self, kind: str, key: str, role: Role, who: str) -> str:
        if kind not in KINDS:
            raise ValueError(f"page kind {kind!r}: must be one of {', '.join(KINDS)}")
        ticket = secrets.token_urlsafe(18)
        with self._lock:
            self._tickets[ticket] = Ticket(kind, key, role, who)
        return ticket

    def revoke(self, ticket: str) -> None:
        with self._lock:
            self._tickets.pop(ticket, None)

    def lookup(self, path: str | None) -> Ticket | None:
        if not path or not path.startswith(TICKET_PREFIX):
            return None
        with self._lock:
            return self._tickets.get(path[len(TICKET_PREFIX) :].partition("?")[0])


LOCAL = Ticket("standalone", "", Role.ENGINEER, "local")


def connection_path(server: viser.ViserServer, client_id: int) -> str | None:
    """The request path of a client's websocket (viser internals; None if they changed)."""
    try:
        return server._websock_server._live_connections[client_id].request.path
    except (AttributeError, KeyError):
        return None


@dataclasses.dataclass
class ViewClient:
    client: viser.ClientHandle
    ticket: Ticket
    camera: ClientCamera
    panel: Any = None  # server.view_panel.Panel for standalone clients
