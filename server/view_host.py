"""The 3D view's own process: ``python -m server.view_host --fd N --port P``.

The web server starts it (server/view_process.py) with one end of a Unix socket pair as file
descriptor N, and talks to it over that (server/view_channel.py). Here run the viser server,
the viz thread and yourdfpy's forward kinematics (server/viser_view.py): none of it shares the
web server's GIL, whose event loop reads the stop requests.

Scheduling: the process begins as its parent's thread was and first sets itself to
SCHED_OTHER at nice 0, before it imports viser, so that none of its threads runs above a
normal process (the web server's loop is real-time where permitted, its threads nice -10).

The main thread reads the channel; the panel's buttons (viser's thread pool) send commands
and wait for their replies. When the channel closes (the server is gone) the view stops and
the process exits: it never outlives its server. SIGINT and SIGTERM are ignored (they reach
the whole process group when the server is stopped; the server then stops the view itself,
and kills it if it hangs).
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import os
import signal
import socket
import sys
import threading
from typing import Any

from server.view_channel import MAX_LINE, decode, encode  # json only: no threads, no viser

VIEW_NICE = 0


def normal_priority() -> str:
    """This process's main thread (and so every thread it starts) at SCHED_OTHER, nice 0."""
    done = []
    if hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            done.append("SCHED_OTHER")
    if hasattr(os, "setpriority"):
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), VIEW_NICE)
            done.append(f"nice {VIEW_NICE}")
    return ", ".join(done) or "unchanged"


class Channel:
    """The view's end of the channel: blocking writes under a lock, from any thread; requests
    (a panel command) wait for the reply with their id, which the main thread's reader hands
    over (`deliver`)."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._write_lock = threading.Lock()
        self._ids = itertools.count(1)
        self._waiting: dict[int, tuple[threading.Event, list[dict[str, Any]]]] = {}
        self._lock = threading.Lock()
        self.closed = False

    def send(self, message: dict[str, Any]) -> None:
        with self._write_lock:
            self.sock.sendall(encode(message))

    def request(self, message: dict[str, Any], timeout_s: float) -> dict[str, Any] | None:
        """Send with a fresh id; the reply, or None after timeout_s or when the channel closed."""
        ident = next(self._ids)
        event, box = threading.Event(), list[dict[str, Any]]()
        with self._lock:
            self._waiting[ident] = (event, box)
        try:
            if self.closed:
                return None
            self.send({**message, "id": ident})
            event.wait(timeout_s)
            return box[0] if box else None
        except OSError:
            return None
        finally:
            with self._lock:
                self._waiting.pop(ident, None)

    def deliver(self, reply: dict[str, Any]) -> None:
        with self._lock:
            waiting = self._waiting.get(reply.get("id"))  # type: ignore[arg-type]
        if waiting is not None:
            waiting[1].append(reply)
            waiting[0].set()

    def close(self) -> None:
        self.closed = True
        with self._lock:
            for event, _ in self._waiting.values():
                event.set()


def channel_commands(channel: Channel, timeout_s: float, ticket: Any = None) -> Any:
    """The panel's commands, sent to the web server (server/view_commands.py runs them there);
    `for_client(ticket)`: the commands of one browser's panel."""
    from server.view_clients import LOCAL
    from server.view_commands import PanelButtons

    class ChannelCommands(PanelButtons):
        def for_client(self, other: Any) -> Any:
            return channel_commands(channel, timeout_s, other)

        def _run(self, name: str) -> tuple[bool, str]:
            # a browser on viser's own loopback port (no ticket) is LOCAL; a refused one ""
            text = getattr(ticket, "text", "") or ("local" if ticket == LOCAL else "")
            reply = channel.request({"t": "command", "name": name, "ticket": text}, timeout_s)
            if reply is None:
                return False, f"the server did not answer within {timeout_s:g} s"
            return bool(reply.get("ok")), str(reply.get("message") or "")

    return ChannelCommands()


def serve(sock: socket.socket, port: int) -> int:
    """Run the view until the channel says stop or closes; the exit status."""
    from server.view_clients import Tickets
    from server.viser_view import start_view

    channel = Channel(sock)
    lines = sock.makefile("rb")
    hello = decode(lines.readline(MAX_LINE) or b'{"t":"eof"}')
    if hello["t"] != "hello":
        print(f"pipebolt view: expected hello, got {hello['t']!r}", file=sys.stderr)
        return 2
    callbacks: list[Any] = []

    def subscribe(callback: Any) -> Any:
        callbacks.append(callback)
        return lambda: callbacks.remove(callback) if callback in callbacks else None

    commands = channel_commands(channel, float(hello.get("timeout_s", 10.0)))
    tickets = Tickets(bytes.fromhex(hello["secret"]))
    try:
        view = start_view("127.0.0.1", port, subscribe, commands, tickets=tickets)
    except Exception as exc:
        channel.send({"t": "error", "message": f"{type(exc).__name__}: {exc}"})
        return 1
    channel.send({"t": "ready", "port": view.port})
    try:
        for line in iter(lambda: lines.readline(MAX_LINE), b""):
            message = decode(line)
            kind = message["t"]
            if kind == "tel":
                for callback in list(callbacks):
                    callback(message["m"])
            elif kind == "reply":
                channel.deliver(message)
            elif kind == "camera":
                n = view.pick_camera(None, str(message["preset"]), key=str(message["key"]))
                channel.send({"t": "reply", "id": message["id"], "clients": n})
            elif kind == "stop":
                break
    except (OSError, ValueError) as exc:  # the server went away, or sent garbage
        print(f"pipebolt view: channel: {type(exc).__name__}: {exc}", file=sys.stderr)
    finally:
        channel.close()
        view.stop()
    return 0


def main(argv: list[str] | None = None) -> int:
    priority = normal_priority()  # first: before anything starts a thread
    # Ctrl-C at a terminal, and `timeout` or a service manager stopping the server, signal the
    # whole process group: the server decides when the view stops (the channel's stop, or its
    # closing when the server is gone), so the view is not restarted while the server exits
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    parser = argparse.ArgumentParser(prog="python -m server.view_host")
    parser.add_argument("--fd", type=int, required=True, help="the channel's socket")
    parser.add_argument("--port", type=int, required=True, help="viser's loopback port (0: any)")
    args = parser.parse_args(argv)
    sock = socket.socket(fileno=args.fd)
    if os.environ.get("PIPEBOLT_VIEW_VERBOSE"):
        print(f"pipebolt view process {os.getpid()}: {priority}", file=sys.stderr, flush=True)
    try:
        return serve(sock, args.port)
    finally:
        sock.close()


if __name__ == "__main__":
    sys.exit(main())
