"""The server's half of the operator-link watchdog: forward lease renewals to the controller,
and put the controller's link events into the audit log.

`LeaseForwarder` is `app.state.renew_lease(identity)`: called after every successful
authentication (server.auth.identify() calls app.state.renew_lease; and the telemetry
websocket), from any thread (sync dependencies run in the thread pool). It forwards at most
one `renew` link message per `min_interval_s` (fire-and-forget, docs/link-protocol.md): the
controller's lease then lags the newest renewal by at most that much, so the watchdog can only
trip early, never late.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from typing import Any

log = logging.getLogger("pipebolt.server")

MIN_INTERVAL_S = 0.05  # at most one renew message per 50 ms
LINK_EVENTS = ("link_lost", "link_restored", "resumed")  # audited (who="controller")


class LeaseForwarder:
    """min_interval_s: at most one renew message per this [s]; clock: CLOCK_MONOTONIC [s]."""

    def __init__(self, min_interval_s: float = MIN_INTERVAL_S, clock=time.monotonic):
        self.min_interval_s = min_interval_s
        self.clock = clock
        self._loop: asyncio.AbstractEventLoop | None = None
        self._link: Any = None
        self._lock = threading.Lock()
        self._last = -float("inf")
        self.forwarded = 0
        self._sending: set[asyncio.Future] = set()

    def bind(self, loop: asyncio.AbstractEventLoop | None, link: Any) -> None:
        """The event loop and the controller link (the lifespan); None: unbind."""
        self._loop, self._link = loop, link

    def __call__(self, identity: Any = None) -> None:
        loop, link = self._loop, self._link
        if loop is None or link is None:
            return
        now = self.clock()
        with self._lock:
            if now - self._last < self.min_interval_s:
                return
            self._last = now
        who = str(getattr(identity, "name", identity or ""))
        with contextlib.suppress(RuntimeError):  # the loop is closing
            loop.call_soon_threadsafe(self._send, link, who)

    def _send(self, link: Any, who: str) -> None:
        notify = getattr(link, "notify", None)  # a link without it (a test's) is not watched
        if notify is not None and link.connected:
            self.forwarded += 1
            task = asyncio.ensure_future(notify("renew", {"who": who}))
            self._sending.add(task)
            task.add_done_callback(self._sending.discard)


def renew(app_state: Any, identity: Any) -> None:
    """app.state.renew_lease(identity), if the app has one."""
    hook = getattr(app_state, "renew_lease", None)
    if hook is not None:
        hook(identity)


def audit_link_event(app_state: Any, msg: dict) -> None:
    """A link_lost / link_restored / resumed event into the audit log, if the app has one."""
    audit = getattr(app_state, "audit", None)
    if audit is None or msg.get("type") != "event" or msg.get("kind") not in LINK_EVENTS:
        return
    fields = ("action", "age_s", "timeout_s", "phase", "paused_s", "outage_s")
    detail = ", ".join(f"{k}={msg[k]}" for k in fields if msg.get(k) is not None)
    try:
        audit.record(
            who="controller",
            role="-",
            client="-",
            route=f"event:{msg['kind']}",
            body_sha256="",
            status=0,
            detail=f"run {msg.get('run_id')}: {detail}",
        )
    except Exception as exc:  # the audit must never take the feed down
        log.error("audit of %s failed: %r", msg.get("kind"), exc)
