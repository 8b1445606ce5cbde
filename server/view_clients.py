"""Which browser is which: tickets the /view/ proxy issues, and the view's record of each client.

The proxy (server/view_proxy.py) authenticates a browser, then opens its upstream websocket to
viser on the path ``/pipebolt/<ticket>``; the ticket names the page kind ("embedded": the
dashboard's iframe, no panel; "standalone": /view/ with its panel), the page's key (the
dashboard addresses its own iframe's camera with it), the caller's token name and role, and
its address (for the audit of the panel's commands). A client that connects to viser's loopback
port directly (no ticket) is a local standalone client.

A ticket carries its fields itself, signed (HMAC-SHA256 with a secret both sides hold): the
view runs in a process of its own (server/view_process.py), so the proxy's registry is not
where the view looks. A ticket is good for TICKET_TTL_S after it was issued (it is used once,
as its websocket opens) and until it is revoked in the same process. A path with the ticket
prefix whose ticket is forged, expired or revoked gets the smallest role (``REFUSED``).

viser 1.1 does not give a ClientHandle its websocket's request path; ``connection_path`` reads it
from the server's live connections (private, pinned by tests/test_view_proxy.py).
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import hmac
import json
import secrets
import threading
import time
from typing import Any

import viser

from server.auth import Role
from server.view_camera import ClientCamera

TICKET_PREFIX = "/pipebolt/"
KINDS = ("embedded", "standalone")


TICKET_TTL_S = 30.0
SIGNATURE_BYTES = 16


@dataclasses.dataclass(frozen=True)
class Ticket:
    kind: str
    key: str
    role: Role
    who: str
    client: str = ""  # the browser's address, as the proxy saw it
    text: str = ""  # the signed ticket itself (lookup sets it)


def _b64(data: bytes) -> str:
    return base64.urlsafe_b64encode(data).rstrip(b"=").decode()


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


class Tickets:
    """Signed tickets (thread-safe). secret: shared with the view's process (random if None);
    clock: wall time [s] (both processes read the same one)."""

    def __init__(self, secret: bytes | None = None, clock: Any = time.time) -> None:
        self.secret = secret if secret is not None else secrets.token_bytes(32)
        self.clock = clock
        self._lock = threading.Lock()
        self._revoked: dict[str, float] = {}  # ticket -> its expiry

    def _sign(self, payload: bytes) -> bytes:
        return hmac.new(self.secret, payload, hashlib.sha256).digest()[:SIGNATURE_BYTES]

    def issue(self, kind: str, key: str, role: Role, who: str, client: str = "") -> str:
        if kind not in KINDS:
            raise ValueError(f"page kind {kind!r}: must be one of {', '.join(KINDS)}")
        fields = {
            "k": kind, "y": key, "r": int(role), "w": who, "c": client,
            "e": round(self.clock() + TICKET_TTL_S, 3), "n": secrets.token_urlsafe(6),
        }  # fmt: skip
        payload = json.dumps(fields, separators=(",", ":")).encode()
        return f"{_b64(payload)}.{_b64(self._sign(payload))}"

    def revoke(self, ticket: str) -> None:
        now = self.clock()
        with self._lock:
            self._revoked = {t: e for t, e in self._revoked.items() if e > now}
            self._revoked[ticket] = now + TICKET_TTL_S

    def lookup(self, path: str | None) -> Ticket | None:
        """The ticket of a websocket's request path; None without the ticket prefix, REFUSED
        when the ticket is not good (forged, malformed, expired or revoked)."""
        if not path or not path.startswith(TICKET_PREFIX):
            return None
        return self.verify(path[len(TICKET_PREFIX) :].partition("?")[0])

    def verify(self, ticket: str, *, fresh: bool = True) -> Ticket:
        """The ticket's fields, or REFUSED if it is forged, malformed or revoked, or (fresh)
        expired. fresh=False: a click on a panel that opened with this ticket minutes ago."""
        with self._lock:
            if ticket in self._revoked:
                return REFUSED
        try:
            encoded, _, signature = ticket.partition(".")
            payload = _unb64(encoded)
            if not hmac.compare_digest(_unb64(signature), self._sign(payload)):
                return REFUSED
            f = json.loads(payload)
            if fresh and float(f["e"]) < self.clock():
                return REFUSED
            fields = (str(f["k"]), str(f["y"]), Role(int(f["r"])), str(f["w"]), str(f["c"]))
            return Ticket(*fields, text=ticket)
        except (ValueError, KeyError, TypeError):  # binascii.Error is a ValueError
            return REFUSED


LOCAL = Ticket("standalone", "", Role.ENGINEER, "local", "loopback")
REFUSED = Ticket("standalone", "", Role.VIEWER, "-", "")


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
