"""Commands from any thread to the control loop thread, and the stop requests that overtake
them.

A command (`call`) runs on the loop thread at the top of its next cycle and hands its result
or exception back to the caller. A stop never waits in the queue: `request_stop` counts a
token and sets the cycle's flag at once, the loop applies it in its next step and records when
(`stop_applied`), and until then `drain` holds every command back, so a stop asked before a
command always takes effect before it (a stop, then a reset, never resets first).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from controller.errors import PipeboltError

from .refusals import Conflict


class Mailbox:
    """loop_alive: whether the loop thread runs (a call to a dead loop is refused at once)."""

    def __init__(self, loop_alive: Callable[[], bool]):
        self._loop_alive = loop_alive
        self._commands: queue.SimpleQueue = queue.SimpleQueue()
        self._deferred: tuple | None = None  # a command held back behind a pending stop
        self.token = 0  # stops requested
        self.applied = 0  # the last stop token the loop applied
        self._requested_at = 0.0
        self._info: dict = {}
        self._lock = threading.Lock()
        self._cond = threading.Condition()

    # ---- any thread ------------------------------------------------------------------------
    def call(self, fn: Callable[[], Any], timeout: float = 2.0) -> Any:
        """Run fn on the loop thread at the top of its next cycle; its result or exception."""
        if not self._loop_alive():
            raise Conflict("the control loop is not running")
        fut: Future = Future()
        self._commands.put((fn, fut))
        try:
            return fut.result(timeout)
        except TimeoutError:
            raise PipeboltError(f"the control loop did not answer within {timeout:g} s") from None

    def request_stop(self, mark: Callable[[], None], flag: Callable[[], None]) -> int:
        """Count a stop and return its token. mark() runs first (the caller's state change:
        the loop must see it once it sees the token), flag() last (a step that sees the flag
        sees the token)."""
        with self._lock:
            self._requested_at = time.monotonic()
            mark()
            self.token += 1
            flag()
            return self.token

    def wait_applied(self, token: int, timeout: float = 1.0) -> tuple[bool, dict]:
        """Block until the loop applied stop `token`: (applied, when and in which cycle)."""
        with self._cond:
            applied = self._cond.wait_for(lambda: self.applied >= token, timeout)
            return applied, dict(self._info)

    # ---- the loop thread -------------------------------------------------------------------
    @property
    def stop_pending(self) -> bool:
        return self.token != self.applied

    def stop_applied(self, token: int, cycle: int, t: float) -> None:
        """The loop applied stop `token` in cycle `cycle` at robot time t [s]."""
        now = time.monotonic()
        info = {
            "requested_monotonic": self._requested_at,
            "applied_monotonic": now,
            "applied_cycle": cycle,
            "t": t,
            "latency_ms": 1e3 * (now - self._requested_at),
        }
        with self._cond:
            self._info = info
            self.applied = token
            self._cond.notify_all()

    def drain(self) -> None:
        """Run queued commands, but none while a stop is pending: a command taken after a stop
        was asked (the token is counted before the caller can queue anything else) waits for
        the next cycle, which applies the stop first."""
        while True:
            if self._deferred is not None:
                item, self._deferred = self._deferred, None
            else:
                try:
                    item = self._commands.get_nowait()
                except queue.Empty:
                    return
            if self.stop_pending:
                self._deferred = item
                return
            fn, fut = item
            try:
                fut.set_result(fn())
            except Exception as exc:
                fut.set_exception(exc)
