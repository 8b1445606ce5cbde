"""The local websocket link between the controller process (server side) and the web server
process (client side). Protocol: docs/link-protocol.md.

`LinkServer` runs in the controller process on its asyncio loop; every command but `stop` runs
in its own task (the slow ones in a worker thread), so nothing waits behind a start. `stop` is
handled as soon as its message is read: `session.stop()` is called right there; so is `renew`
(the operator-link lease, fire-and-forget: no reply).
`LinkClient` runs on the caller's event loop: `connect()` (one attempt) or `start()` (keep
reconnecting), `request()` with ids and a timeout, `next_message()` / `on_message` for the
unsolicited telemetry and events, `connected` and `last_error`.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
import time
from collections.abc import Callable
from typing import Any

from websockets.asyncio.client import ClientConnection, connect
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI

from .jsonsafe import json_safe
from .link_protocol import (
    COMMANDS,
    DEFAULT_TELEMETRY_HZ,
    MAX_TELEMETRY_HZ,
    RENEW,
    Message,
    error_reply,
    reply,
)
from .refusals import Rejected

log = logging.getLogger("pipebolt.link")


def _dumps(msg: Message) -> str:
    try:
        return json.dumps(msg, separators=(",", ":"), allow_nan=False)
    except ValueError:  # JSON has no NaN/inf: send them as null
        return json.dumps(json_safe(msg), separators=(",", ":"), allow_nan=False)


# ---- controller side ------------------------------------------------------------------------
class LinkServer:
    """Serves a pipebolt.session.Session on ws://host:port (port 0: any free port)."""

    def __init__(
        self,
        session,
        host: str = "127.0.0.1",
        port: int = 0,
        telemetry_hz: float = DEFAULT_TELEMETRY_HZ,
    ):
        self.session = session
        self.host, self.port = host, port
        self.telemetry_hz = telemetry_hz
        self._server: Server | None = None
        self._rates: dict[ServerConnection, float] = {}

    async def start(self) -> int:
        """Listen; returns the bound port."""
        self._server = await serve(
            self._handle, self.host, self.port, compression=None, max_size=2**20, close_timeout=1.0
        )
        self.port = self._server.sockets[0].getsockname()[1]
        return self.port

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()

    @property
    def clients(self) -> int:
        return len(self._rates)

    async def _handle(self, ws: ServerConnection) -> None:
        self._rates[ws] = self.telemetry_hz
        sender = asyncio.create_task(self._send_telemetry(ws))
        tasks: set[asyncio.Task] = set()
        try:
            async for raw in ws:
                try:
                    msg = json.loads(raw)
                    cmd, msg_id = msg.get("cmd"), msg.get("id")
                    args = msg.get("args") or {}
                except (ValueError, AttributeError):
                    await ws.send(_dumps(error_reply(None, ValueError("not a JSON object"))))
                    continue
                if cmd == RENEW:  # the operator-link lease: at once, no reply
                    who = args.get("who") if isinstance(args, dict) else None
                    self.session.renew(str(who or ""))
                    continue
                if cmd == "stop":  # at once, before anything else this connection asked
                    received = time.monotonic()
                    token = self.session.stop()
                    coro = self._stop_reply(ws, msg_id, token, received)
                else:
                    coro = self._dispatch(ws, msg_id, cmd, args)
                task = asyncio.create_task(coro)
                tasks.add(task)
                task.add_done_callback(tasks.discard)
        except ConnectionClosed:
            pass
        finally:
            sender.cancel()
            self._rates.pop(ws, None)

    async def _stop_reply(
        self, ws: ServerConnection, msg_id: Any, token: int, received: float
    ) -> None:
        info = await asyncio.to_thread(self.session.wait_stop_applied, token, 1.0)
        await _send(ws, reply(msg_id, {**info, "received_monotonic": received}))

    async def _dispatch(self, ws: ServerConnection, msg_id: Any, cmd: Any, args: dict) -> None:
        try:
            data = await self._run(ws, cmd, args)
            out = reply(msg_id, data)
        except Exception as exc:
            out = error_reply(msg_id, exc)
            if out["status"] == 500:
                log.error("%s failed: %r", cmd, exc)
        await _send(ws, out)

    async def _run(self, ws: ServerConnection, cmd: Any, args: dict) -> Any:
        s = self.session
        if not isinstance(args, dict):
            raise Rejected("args must be a JSON object", "args")
        if cmd == "status":
            return s.status()
        if cmd == "telemetry":
            return s.telemetry()
        if cmd == "get_gains":
            return s.get_gains()
        if cmd == "start":
            return await asyncio.to_thread(lambda: s.start(**args))
        if cmd == "calibrate":
            return await asyncio.to_thread(s.calibrate)
        if cmd == "reset":
            return await asyncio.to_thread(s.reset)
        if cmd == "resume":
            return await asyncio.to_thread(s.resume)
        if cmd == "set_gains":
            return await asyncio.to_thread(s.set_gains, args)
        if cmd == "telemetry_rate":
            hz = args.get("hz")
            if not isinstance(hz, int | float) or not 1.0 <= hz <= MAX_TELEMETRY_HZ:
                raise Rejected(f"hz = {hz!r}: must be within [1, {MAX_TELEMETRY_HZ:g}]", "hz")
            self._rates[ws] = float(hz)
            s.set_telemetry_rate(max(self._rates.values()))
            return {"hz": float(hz)}
        raise Rejected(f"unknown command {cmd!r}; commands are: {', '.join(COMMANDS)}", "cmd")

    async def _send_telemetry(self, ws: ServerConnection) -> None:
        """Newest snapshot and new events at this connection's rate; never a backlog."""
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        last_seq = -1
        event_seq, _ = self.session.events_since(0)
        with contextlib.suppress(ConnectionClosed):
            while True:
                event_seq, events = self.session.events_since(event_seq)
                for e in events:
                    await ws.send(_dumps(e))
                snap = self.session.telemetry()
                if snap and snap["seq"] != last_seq:
                    last_seq = snap["seq"]
                    await ws.send(_dumps(snap))
                next_t = max(next_t + 1.0 / self._rates.get(ws, self.telemetry_hz), loop.time())
                await asyncio.sleep(next_t - loop.time())


async def _send(ws, msg: Message) -> None:
    with contextlib.suppress(ConnectionClosed):
        await ws.send(_dumps(msg))


# ---- server side (client of the controller) ---------------------------------------------------
class LinkClient:
    """Client end of the link, on the caller's event loop.

    on_message: called (on that loop) with every telemetry or event message; the same messages
    also go to a bounded queue read with `next_message()` (oldest dropped when full).
    """

    def __init__(
        self,
        url: str,
        *,
        on_message: Callable[[Message], None] | None = None,
        reconnect_s: float = 0.5,
        open_timeout_s: float = 2.0,
        queue_size: int = 256,
    ):
        self.url = url
        self.on_message = on_message
        self.reconnect_s = reconnect_s
        self.open_timeout_s = open_timeout_s
        self.latest_telemetry: Message | None = None
        self._ws: ClientConnection | None = None
        self._reader: asyncio.Task | None = None
        self._keeper: asyncio.Task | None = None
        self._pending: dict[int, asyncio.Future] = {}
        self._ids = itertools.count(1)
        self._queue: asyncio.Queue[Message] = asyncio.Queue(queue_size)
        self._last_error: str | None = "not connected yet"
        self._closing = False

    @property
    def connected(self) -> bool:
        return self._ws is not None

    @property
    def last_error(self) -> str | None:
        return self._last_error

    async def connect(self) -> None:
        """One connection attempt; raises ConnectionError (and keeps the reason in last_error)."""
        if self._ws is not None:
            return
        try:
            ws = await connect(
                self.url,
                open_timeout=self.open_timeout_s,
                close_timeout=1.0,
                compression=None,
                max_size=2**22,
            )
        except (OSError, TimeoutError, InvalidHandshake, InvalidURI) as exc:
            self._last_error = f"cannot connect to {self.url}: {exc or type(exc).__name__}"
            raise ConnectionError(self._last_error) from None
        self._ws, self._last_error = ws, None
        self._reader = asyncio.create_task(self._read(ws))

    async def start(self) -> None:
        """Keep connected in the background: reconnect every reconnect_s after a drop."""
        if self._keeper is None:
            self._keeper = asyncio.create_task(self._keep())

    async def wait_connected(self, timeout: float) -> bool:
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout
        while not self.connected and loop.time() < end:
            await asyncio.sleep(0.02)
        return self.connected

    async def close(self) -> None:
        self._closing = True
        ws = self._ws
        if self._keeper is not None:
            self._keeper.cancel()
        if ws is not None:
            with contextlib.suppress(Exception):
                await ws.close()
        for task in (self._keeper, self._reader):
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
        self._drop("link closed")

    async def __aenter__(self) -> LinkClient:
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    async def request(self, cmd: str, args: dict | None = None, timeout: float = 5.0) -> Message:
        """Send a command and wait for its reply (ok or not). Raises ConnectionError when
        not connected or the link drops, TimeoutError when no reply comes within timeout [s]."""
        ws = self._ws
        if ws is None:
            raise ConnectionError(self._last_error or "link not connected")
        msg_id = next(self._ids)
        fut = asyncio.get_running_loop().create_future()
        self._pending[msg_id] = fut
        try:
            await ws.send(_dumps({"id": msg_id, "cmd": cmd, "args": args or {}}))
            return await asyncio.wait_for(fut, timeout)
        except ConnectionClosed as exc:
            raise ConnectionError(f"link closed: {exc}") from None
        except TimeoutError:
            raise TimeoutError(f"no reply to {cmd!r} within {timeout:g} s") from None
        finally:
            self._pending.pop(msg_id, None)

    async def notify(self, cmd: str, args: dict | None = None) -> bool:
        """Send a message that has no reply (`renew`); False when not connected."""
        ws = self._ws
        if ws is None:
            return False
        try:
            await ws.send(_dumps({"cmd": cmd, "args": args or {}}))
        except ConnectionClosed:
            return False
        return True

    async def next_message(self) -> Message:
        """The next telemetry or event message."""
        return await self._queue.get()

    async def _keep(self) -> None:
        while not self._closing:
            if self._ws is None:
                with contextlib.suppress(ConnectionError):
                    await self.connect()
            reader = self._reader
            if self._ws is not None and reader is not None:
                with contextlib.suppress(Exception):
                    await asyncio.shield(reader)
            await asyncio.sleep(self.reconnect_s)

    async def _read(self, ws: ClientConnection) -> None:
        try:
            async for raw in ws:
                self._on_raw(raw)
            self._drop("the controller closed the link")
        except ConnectionClosed as exc:
            self._drop(f"link lost: {exc}")
        except asyncio.CancelledError:
            self._drop("link closed")
            raise

    def _on_raw(self, raw: str | bytes) -> None:
        try:
            msg = json.loads(raw)
        except ValueError:
            return
        if "type" in msg:
            if msg["type"] == "telemetry":
                self.latest_telemetry = msg
            if self._queue.full():
                self._queue.get_nowait()
            self._queue.put_nowait(msg)
            if self.on_message is not None:
                try:
                    self.on_message(msg)
                except Exception as exc:
                    log.error("on_message failed: %r", exc)
            return
        fut = self._pending.get(msg.get("id"))
        if fut is not None and not fut.done():
            fut.set_result(msg)

    def _drop(self, reason: str) -> None:
        if self._ws is not None or reason != "link closed":
            self._last_error = reason
        self._ws = None
        for fut in self._pending.values():
            if not fut.done():
                fut.set_exception(ConnectionError(reason))
        self._pending.clear()


# ---- one-shot helpers for the command line ----------------------------------------------------
async def request_once(
    url: str, cmd: str, args: dict | None = None, timeout: float = 5.0
) -> Message:
    """Connect, send one command, return its reply, disconnect."""
    client = LinkClient(url, open_timeout_s=timeout)
    try:
        await client.connect()
        return await client.request(cmd, args, timeout)
    finally:
        await client.close()


def request_sync(url: str, cmd: str, args: dict | None = None, timeout: float = 5.0) -> Message:
    return asyncio.run(request_once(url, cmd, args, timeout))


def wait_ready(
    url: str, timeout: float = 20.0, is_alive: Callable[[], bool] = lambda: True
) -> dict:
    """Poll `status` until the controller answers; returns its status. Raises TimeoutError."""
    end = time.monotonic() + timeout
    last = ""
    while time.monotonic() < end and is_alive():
        try:
            r = request_sync(url, "status", timeout=1.0)
            if r.get("ok"):
                return r["data"]
        except (ConnectionError, TimeoutError, OSError) as exc:
            last = str(exc)
        time.sleep(0.1)
    raise TimeoutError(f"controller at {url} not ready within {timeout:g} s ({last})")
