"""The 3D view in a process of its own, started and watched by the web server.

Why: the view's work (yourdfpy's forward kinematics, viser's scene updates and websocket
sends) is Python, and in the web server's process it held the GIL that the event loop needs to
read a stop request. With a browser drawing the 3D view on the same machine that work was
preempted while it held the GIL, and a stop waited up to 150 ms (docs/results.md, "Session 7").
In its own process it shares nothing with the stop path but the CPUs, where the web server's
loop runs first.

`ViewProcess` is what `app.state.view` is for the /view/ proxy (server/view_proxy.py): the
viser `port`, the `tickets` it signs for each browser, `pick_camera`, and `ready`. It
- starts ``python -m server.view_host`` (server/view_host.py) with one end of a socket pair,
  from a worker thread (the event loop's thread may be real-time: a child forked from it
  would start real-time too);
- sends it every telemetry message of the hub (the newest only, when it reads slowly);
- runs its panel's commands (server/view_commands.py: role check, audit, lease) and answers;
- restarts it RESTART_S after it exits, however it exited, until the server stops; meanwhile
  `ready` is False and the proxy answers 503.
The channel's messages are in server/view_channel.py.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

from server.view_channel import MAX_LINE, decode, encode, telemetry_line
from server.view_clients import LOCAL, Tickets
from server.view_commands import panel_command

log = logging.getLogger("pipebolt.server")
ROOT = Path(__file__).resolve().parent.parent
START_TIMEOUT_S = 120.0  # first start: imports and the robot's meshes, on a slow machine
RESTART_S = 1.0  # the first restart's delay; doubled after each start that never got ready
MAX_RESTART_S = 30.0
STOP_TIMEOUT_S = 5.0
CAMERA_TIMEOUT_S = 2.0


class ViewProcess:
    """state: the app's state (commands, audit, renew_lease); hub: the TelemetryHub; port:
    viser's loopback port (0: any free one, a new one after a restart)."""

    def __init__(self, state: Any, hub: Any, port: int, *, restart_s: float = RESTART_S):
        self.state, self.hub, self.requested_port = state, hub, port
        self.restart_s = restart_s
        self.tickets = Tickets()
        self.port = port
        self.ready = False
        self.starts = 0
        self.last_exit: int | None = None
        self.last_error: str | None = None
        self.process: subprocess.Popen | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._ready: asyncio.Future[bool] | None = None
        self._replies: dict[int, asyncio.Future[dict[str, Any]]] = {}
        self._ids = itertools.count(1)
        self._stopping = False
        self._was_ready = False
        self._tasks: list[asyncio.Task] = []
        self._commands: set[asyncio.Task] = set()

    # ---- lifecycle -------------------------------------------------------------------------
    async def start(self, timeout_s: float = START_TIMEOUT_S) -> bool:
        """Start the process and wait until its viser listens (or it failed, or timeout_s);
        it is watched, and restarted, from then on either way. True if it is ready."""
        loop = asyncio.get_running_loop()
        self._ready = loop.create_future()
        self._tasks = [
            asyncio.create_task(self._supervise(), name="view-process"),
            asyncio.create_task(self._forward(), name="view-telemetry"),
        ]
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(asyncio.shield(self._ready), timeout_s)
        return self.ready

    async def aclose(self) -> None:
        """Ask the process to stop, and kill it if it has not within STOP_TIMEOUT_S; the port
        is free when this returns."""
        self._stopping = True
        self.ready = False
        with contextlib.suppress(Exception):
            await self._send({"t": "stop"})
        process = self.process
        if process is not None:
            try:
                await asyncio.wait_for(asyncio.to_thread(process.wait), STOP_TIMEOUT_S)
            except TimeoutError:  # it ignores SIGTERM (server/view_host.py)
                process.kill()
                await asyncio.to_thread(process.wait)
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task

    async def _supervise(self) -> None:
        """Run the process, again after it exits: after restart_s, doubled (up to
        MAX_RESTART_S) for every start in a row that never got ready (a view that cannot start,
        e.g. its port taken, must not load the robot's computer once a second)."""
        delay = self.restart_s
        while not self._stopping:
            self._was_ready = False
            try:
                code = await self._run_once()
            except Exception as exc:  # could not even start it
                code, self.last_error = None, f"{type(exc).__name__}: {exc}"
            self.ready = False
            self.last_exit = code
            if self._stopping:
                return
            delay = self.restart_s if self._was_ready else delay
            if self.last_error is None:
                self.last_error = f"exit status {code}"
            log.warning("3D view process ended (%s); restarting in %g s", self.last_error, delay)
            if self._ready is not None and not self._ready.done():
                self._ready.set_result(False)  # start() stops waiting; the next one may work
            await asyncio.sleep(delay)
            delay = min(2.0 * delay, MAX_RESTART_S)

    async def _run_once(self) -> int:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            command = [sys.executable, "-m", "server.view_host", "--fd", str(theirs.fileno())]
            command += ["--port", str(self.requested_port)]
            # from a worker thread (SCHED_OTHER): the child must not inherit the loop's class
            self.process = await asyncio.to_thread(
                subprocess.Popen, command, pass_fds=(theirs.fileno(),), cwd=ROOT,
                stdin=subprocess.DEVNULL,
            )  # fmt: skip
        except BaseException:
            ours.close()
            raise
        finally:
            theirs.close()
        self.starts += 1
        process = self.process
        assert process is not None
        reader, writer = await asyncio.open_unix_connection(sock=ours, limit=MAX_LINE)
        self._writer = writer
        try:
            timeout = float(self.state.commands.timeout_s) + 2.0
            hello = {"t": "hello", "secret": self.tickets.secret.hex(), "timeout_s": timeout}
            writer.write(encode(hello))
            await writer.drain()
            await self._read(reader)
        except (OSError, ValueError) as exc:
            self.last_error = f"channel: {type(exc).__name__}: {exc}"
        finally:
            self._writer = None
            self.ready = False
            writer.close()
            for future in self._replies.values():
                if not future.done():
                    future.set_exception(ConnectionError("the 3D view process is gone"))
            self._replies.clear()
        try:  # its channel closed: it is exiting (or hangs: then it is killed)
            return await asyncio.wait_for(asyncio.to_thread(process.wait), STOP_TIMEOUT_S)
        except TimeoutError:
            process.kill()
            return await asyncio.to_thread(process.wait)

    # ---- the channel ---------------------------------------------------------------------
    async def _read(self, reader: asyncio.StreamReader) -> None:
        while True:
            line = await reader.readline()
            if not line:
                return  # the process closed its end: it exits
            message = decode(line)
            kind = message["t"]
            if kind == "ready":
                self.port = int(message["port"])
                self.ready = self._was_ready = True
                self.last_error = None
                log.info("3D view ready on 127.0.0.1:%d", self.port)
                if self._ready is not None and not self._ready.done():
                    self._ready.set_result(True)
            elif kind == "command":
                task = asyncio.create_task(self._command(message))
                self._commands.add(task)  # a reference until done
                task.add_done_callback(self._commands.discard)
            elif kind == "reply":
                future = self._replies.pop(int(message.get("id", 0)), None)
                if future is not None and not future.done():
                    future.set_result(message)
            elif kind == "error":
                self.last_error = str(message.get("message"))
                log.error("3D view process could not start: %s", self.last_error)

    async def _send(self, message: dict[str, Any]) -> bool:
        writer = self._writer
        if writer is None:
            return False
        writer.write(encode(message))
        await writer.drain()
        return True

    async def _command(self, message: dict[str, Any]) -> None:
        """A panel button: its ticket checked here (signed, not revoked: the browser is still
        connected), then run as server/view_commands.py says. "local": a browser on viser's
        loopback port itself, which the view trusts as the in-process view did (LOCAL)."""
        text = str(message.get("ticket", ""))
        ticket = LOCAL if text == "local" else self.tickets.verify(text, fresh=False)
        ok, text = await panel_command(self.state, str(message.get("name")), ticket)
        with contextlib.suppress(Exception):
            await self._send({"t": "reply", "id": message.get("id"), "ok": ok, "message": text})

    async def _forward(self) -> None:
        """Every telemetry message of the hub to the process; the newest only if it is slow."""
        reader = self.hub.add_reader()
        sent = 0
        try:
            while True:
                await reader.wait(None)
                latest = self.hub.latest_json()
                writer = self._writer
                if latest is None or latest[0] == sent or writer is None or not self.ready:
                    continue
                sent = latest[0]
                writer.write(telemetry_line(latest[1]))
                with contextlib.suppress(OSError, ConnectionError):
                    await writer.drain()
        finally:
            self.hub.remove_reader(reader)

    # ---- what the proxy asks --------------------------------------------------------------
    async def pick_camera(self, client_id: int | None, preset: str, *, key: str) -> int:
        """A camera preset for the embedded views of page `key`; how many took it (0: none, or
        the process is not ready). client_id must be None (clients live in the process)."""
        if client_id is not None or not self.ready:
            return 0
        ident = next(self._ids)
        future: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._replies[ident] = future
        try:
            if not await self._send({"t": "camera", "id": ident, "key": key, "preset": preset}):
                return 0
            reply = await asyncio.wait_for(future, CAMERA_TIMEOUT_S)
            return int(reply.get("clients", 0))
        except (TimeoutError, OSError, ConnectionError):
            return 0
        finally:
            self._replies.pop(ident, None)

    def health(self) -> dict[str, Any]:
        """For GET /status: is the view up, how often it started, why it last stopped."""
        return {
            "ready": self.ready,
            "pid": self.process.pid if self.process is not None else None,
            "port": self.port,
            "starts": self.starts,
            "last_exit": self.last_exit,
            "last_error": self.last_error,
        }


async def spawn(state: Any, hub: Any, port: int) -> ViewProcess:
    """create_app's spawn_view: the view's process started and waited for (START_TIMEOUT_S);
    a view that did not come up is still returned, watched and restarted."""
    view = ViewProcess(state, hub, port)
    if not await view.start():
        log.error("3D view not ready (%s); /view/ answers 503 until it is", view.last_error)
    return view
