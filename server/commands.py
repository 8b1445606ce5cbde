"""The guarded controller commands that the REST API and the viser view share.

`Commands` forwards each command over the link and turns the reply into a value or one of two
errors: `ControllerUnreachable` (no link, no reply in time; HTTP 503) or `ControllerRefused`
(the controller said no; its status 409/422/500 and the field it names are kept).
`stop()` never waits behind another request: it goes straight to the link with its own short
timeout, and a refusal to stop (nothing to stop) still counts as accepted.

Reads (`status`, `get_gains`) are coalesced: a read that finds the same read in flight, issued
after the last other command was sent, waits for that one's reply instead of sending its own.
Under load N concurrent GET /status then cost the controller one request (its link thread
shares the GIL with the control loop), and a client still reads its own writes: a read issued
before a command it has seen acknowledged is never joined (the link is FIFO, so a read sent after
the command sees its effect). A reply also answers the same read for `READ_MAX_AGE_S` after it
was issued, on the same condition (no command sent since): 200 reads/s then cost the controller
at most 1 / READ_MAX_AGE_S requests per second of each read, a reply at most that old. "A
command sent" counts the commands of every `Commands` in the process (the OPC UA server's has
its own link and loop): a REST read after an OPC UA start sees the start.

The 3D view's panel buttons run these same commands through server/view_commands.py.
"""

from __future__ import annotations

import asyncio
import itertools
import time
from typing import Any, Protocol

from server.schemas import Gains, GainsUpdate

Reply = dict[str, Any]
READS = frozenset({"status", "get_gains"})  # commands without effects, coalesced
READ_MAX_AGE_S = 0.1  # a read's reply answers the same read for this long [s] (5 telemetry periods)


class _Sent:
    """Commands other than reads sent so far by any `Commands` of the process (any thread:
    next() of itertools.count and an attribute store are atomic under the GIL)."""

    count = itertools.count(1)
    last = 0

    @classmethod
    def bump(cls) -> None:
        cls.last = next(cls.count)


class Link(Protocol):
    """What the server needs from pipebolt.link.LinkClient."""

    @property
    def connected(self) -> bool: ...

    @property
    def last_error(self) -> str | None: ...

    async def request(self, cmd: str, args: dict | None = None, timeout: float = 5.0) -> Reply: ...


class ControllerUnreachable(Exception):  # noqa: N818 - a state, not a bug
    """No link to the controller, or no reply in time."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class ControllerRefused(Exception):  # noqa: N818
    """The controller replied ok=false: `status` (409, 422, 500), `error`, and `field`."""

    def __init__(self, status: int, error: str, field: str | None = None):
        super().__init__(error)
        self.status = status
        self.error = error
        self.field = field


class Commands:
    """Controller commands over a link. timeout_s / stop_timeout_s: reply deadlines [s]."""

    def __init__(
        self,
        link: Link,
        timeout_s: float = 5.0,
        stop_timeout_s: float = 1.0,
        read_max_age_s: float = READ_MAX_AGE_S,
        clock: Any = time.monotonic,
    ):
        self.link = link
        self.timeout_s = timeout_s
        self.stop_timeout_s = stop_timeout_s
        self.read_max_age_s = read_max_age_s
        self.clock = clock
        self.reads_sent = self.reads_joined = 0
        # cmd -> (generation, issued at [s], the reply's future): in flight or recently answered
        self._reads: dict[str, tuple[int, float, asyncio.Future[dict[str, Any]]]] = {}

    async def call(self, cmd: str, args: dict | None = None, timeout: float | None = None) -> Reply:
        """The reply of `cmd`, ok or not; raises ControllerUnreachable."""
        if not self.link.connected:
            raise ControllerUnreachable(self.link.last_error or "link not connected")
        timeout = self.timeout_s if timeout is None else timeout
        if cmd not in READS:
            _Sent.bump()  # before it is sent: a read joined after this sees its effect
        try:
            return await self.link.request(cmd, args or {}, timeout=timeout)
        except TimeoutError:
            raise ControllerUnreachable(f"no reply to {cmd!r} within {timeout:g} s") from None
        except (ConnectionError, OSError) as exc:
            raise ControllerUnreachable(str(exc) or type(exc).__name__) from None

    async def _ok(self, cmd: str, args: dict | None = None) -> dict[str, Any]:
        reply = await self.call(cmd, args)
        if not reply.get("ok"):
            raise ControllerRefused(
                int(reply.get("status") or 500),
                str(reply.get("error") or f"{cmd} refused"),
                reply.get("field") or None,
            )
        return reply.get("data") or {}

    async def _read(self, cmd: str) -> dict[str, Any]:
        """`_ok(cmd)` for a read, joining the same read in flight, or answered and issued less
        than read_max_age_s ago, if no command was sent since it was issued (a shallow copy of
        the shared reply each). A failed read is never reused."""
        now = self.clock()
        shared = self._reads.get(cmd)
        if shared is not None:
            generation, issued, future = shared
            fresh = now - issued < self.read_max_age_s
            failed = future.done() and (future.cancelled() or future.exception() is not None)
            if generation == _Sent.last and (fresh or not future.done()) and not failed:
                self.reads_joined += 1
                return dict(await asyncio.shield(future))
        task = asyncio.ensure_future(self._ok(cmd))
        self._reads[cmd] = (_Sent.last, now, task)
        self.reads_sent += 1

        def forget(done: asyncio.Future) -> None:
            failed = done.cancelled() or done.exception() is not None  # (retrieved: not "lost")
            if failed and self._reads.get(cmd, (0, 0.0, None))[2] is done:
                del self._reads[cmd]

        task.add_done_callback(forget)
        return dict(await asyncio.shield(task))  # a cancelled caller leaves it to the others

    async def status(self) -> dict[str, Any]:
        return await self._read("status")

    async def start(self, args: dict | None = None) -> dict[str, Any]:
        return await self._ok("start", args)

    async def calibrate(self) -> dict[str, Any]:
        return await self._ok("calibrate")

    async def reset(self) -> dict[str, Any]:
        return await self._ok("reset")

    async def resume(self) -> dict[str, Any]:
        return await self._ok("resume")

    async def stop(self) -> dict[str, Any]:
        """Always accepted while the controller is reachable; the reply's data is returned."""
        reply = await self.call("stop", timeout=self.stop_timeout_s)
        data = dict(reply.get("data") or {})
        if not reply.get("ok"):
            if int(reply.get("status") or 500) >= 500:  # the controller failed, not refused
                raise ControllerRefused(500, str(reply.get("error") or "stop failed"))
            data.setdefault("note", reply.get("error") or "nothing to stop")
        return data

    async def get_gains(self) -> dict[str, Any]:
        return await self._read("get_gains")

    async def set_gains(self, update: GainsUpdate | dict[str, Any]) -> dict[str, Any]:
        """Validate, then apply all of `update` or nothing. Raises pydantic.ValidationError,
        ControllerRefused (422 with the field if the controller finds it unstable)."""
        if not isinstance(update, GainsUpdate):
            update = GainsUpdate.model_validate(update)
        changes = update.changes()
        if not changes:
            raise ControllerRefused(
                422, f"nothing to change: give any of {', '.join(GainsUpdate.model_fields)}"
            )
        data = await self._ok("set_gains", changes)
        if not set(Gains.model_fields) <= set(data):  # the reply did not echo all the gains
            data = await self.get_gains()
        return data


__all__ = [
    "Commands",
    "ControllerRefused",
    "ControllerUnreachable",
    "Link",
]
