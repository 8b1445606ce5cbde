"""Fan-out of the controller's telemetry: keep only the latest message, wake the readers.

The link delivers telemetry at ~50 Hz. The hub never queues telemetry: a reader that is slow
simply gets the newest message when it next looks (no backlog). Events (rare, and each one
matters) are queued per reader, at most `EVENT_QUEUE` of them.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections import deque
from collections.abc import Callable
from typing import Any

Message = dict[str, Any]
EVENT_QUEUE = 64


class Reader:
    """One consumer of the hub (a websocket client). Wait with `wait()`, then look."""

    def __init__(self) -> None:
        self.events: deque[Message] = deque(maxlen=EVENT_QUEUE)
        self._wake = asyncio.Event()

    def _notify(self) -> None:
        self._wake.set()

    async def wait(self, timeout: float | None) -> None:
        """Return when the hub has published something, or after `timeout` [s]."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._wake.wait(), timeout)
        self._wake.clear()


class TelemetryHub:
    """Latest telemetry and event fan-out. `publish` runs on the server's event loop.

    `latest()` and `subscribe()` are also what the viser view uses (see server.commands).
    """

    def __init__(self) -> None:
        self._latest: tuple[int, Message] | None = None
        self._latest_json: tuple[int, str] | None = None
        self._count = 0
        self._readers: set[Reader] = set()
        self._callbacks: list[Callable[[Message], None]] = []

    def publish(self, message: Message) -> None:
        if message.get("type") == "event":
            for r in self._readers:
                r.events.append(message)
        else:
            self._count += 1
            self._latest = (self._count, message)
        for r in self._readers:
            r._notify()
        if message.get("type") == "event":
            return
        for cb in list(self._callbacks):
            try:
                cb(message)
            except Exception:  # a broken subscriber must not stop the fan-out
                self._callbacks.remove(cb)

    def latest(self) -> tuple[int, Message] | None:
        """(number, message) of the newest telemetry; the number grows by one per message."""
        return self._latest

    def latest_json(self) -> tuple[int, str] | None:
        """`latest()` serialised once, however many readers send it."""
        latest = self._latest
        if latest is None:
            return None
        if self._latest_json is None or self._latest_json[0] != latest[0]:
            self._latest_json = (latest[0], json.dumps(latest[1], separators=(",", ":")))
        return self._latest_json

    def subscribe(self, callback: Callable[[Message], None]) -> Callable[[], None]:
        """Call `callback(telemetry)` on the server's loop for every telemetry message (not
        events); returns the function that unsubscribes.

        The callback must return quickly and must not block (hand work to your own thread).
        """
        self._callbacks.append(callback)
        return lambda: self._callbacks.remove(callback) if callback in self._callbacks else None

    def add_reader(self) -> Reader:
        r = Reader()
        self._readers.add(r)
        return r

    def remove_reader(self, reader: Reader) -> None:
        self._readers.discard(reader)

    @property
    def readers(self) -> int:
        return len(self._readers)
