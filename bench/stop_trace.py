"""`pipebolt ...` with the web server's side of POST /api/v1/stop time-stamped, for
bench/bench_stop_latency.py (bench only: these patches are not part of the server).

    python bench/stop_trace.py serve --api-port ... (any pipebolt command line)

Each response to a POST .../stop carries a header `x-stop-trace` with a JSON object of
CLOCK_MONOTONIC times [s] taken in the server process:
  rx        the request's first bytes read from the socket (uvicorn's protocol)
  asgi      the ASGI application called with its scope (after the HTTP parse)
  link_req  LinkClient.request("stop") entered (after routing and the dependencies)
  link_sent its frame handed to the socket (websockets' send returned)
  link_rep  the controller's reply read
The controller's side is in the reply's data (received_monotonic, requested_monotonic,
applied_monotonic); the client's in the bench. Same clock in all three processes.
STOP_TRACE_OLD=1 in the environment selects the path as it was before server/fast_stop.py.

Also on stderr (the serve log): every garbage collection longer than GC_LOG_MS, every
thread-pool job longer than WORKER_LOG_MS, and with
STOP_TRACE_STALLS=1 every event-loop stall longer than STALL_MS with each thread's stack.
Experiments: STOP_TRACE_VIEW_IN_PROCESS=1 (the 3D view inside the web server's process, as
before server/view_process.py: the baseline of the same run), STOP_TRACE_NO_VIEW=1 (no 3D view).
"""

from __future__ import annotations

import contextvars
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, os.getcwd())  # the checkout under test (the bench runs it as cwd)

STOP = b"POST /api/v1/stop"
_trace: contextvars.ContextVar[dict | None] = contextvars.ContextVar("stop_trace", default=None)
_last_rx = [0.0]


def _patch_rx(cls) -> None:
    original = cls.data_received

    def data_received(self, data: bytes) -> None:
        if data.startswith(STOP):
            _last_rx[0] = time.monotonic()
        original(self, data)

    cls.data_received = data_received


def _patch_asgi() -> None:
    from uvicorn.middleware.proxy_headers import ProxyHeadersMiddleware

    original = ProxyHeadersMiddleware.__call__

    async def call(self, scope, receive, send):
        if (
            scope["type"] != "http"
            or scope["method"] != "POST"
            or scope["path"] != STOP[5:].decode()
        ):
            return await original(self, scope, receive, send)
        trace = {"rx": _last_rx[0], "asgi": time.monotonic()}
        _trace.set(trace)

        async def traced_send(message):
            if message["type"] == "http.response.start":
                headers = [
                    *message.get("headers", []),
                    (b"x-stop-trace", json.dumps(trace).encode()),
                ]
                message = {**message, "headers": headers}
            await send(message)

        return await original(self, scope, receive, traced_send)

    ProxyHeadersMiddleware.__call__ = call


def _patch_link() -> None:
    from websockets.asyncio.client import ClientConnection

    from pipebolt.link import LinkClient

    request, send = LinkClient.request, ClientConnection.send

    async def traced_request(self, cmd, args=None, timeout=5.0):
        trace = _trace.get()
        if trace is not None and cmd == "stop":
            trace["link_req"] = time.monotonic()
        reply = await request(self, cmd, args, timeout)
        if trace is not None and cmd == "stop":
            trace["link_rep"] = time.monotonic()
        return reply

    async def traced_send(self, message, text=None):
        await send(self, message, text)
        trace = _trace.get()
        if trace is not None and "link_req" in trace and "link_sent" not in trace:
            trace["link_sent"] = time.monotonic()

    LinkClient.request, ClientConnection.send = traced_request, traced_send


def _select_path() -> None:
    """STOP_TRACE_OLD=1: the web server as before server.fast_stop (the FastAPI route alone,
    the default 5 ms switch interval, normal priority; the controller is as committed)."""
    if os.environ.get("STOP_TRACE_OLD") != "1":
        return
    import server.app

    class Passthrough:
        def __init__(self, app, **_):
            self.app = app

        async def __call__(self, scope, receive, send):
            await self.app(scope, receive, send)

    server.app.FastStop = Passthrough
    server.app.SWITCH_INTERVAL_S = sys.getswitchinterval()
    server.app.raise_thread_nice = lambda: "normal"  # the controller's link thread keeps it
    server.app.raise_thread_fifo = lambda *_: "normal"


GC_LOG_MS = 2.0  # a cyclic garbage collection longer than this is logged


def _log_gc_pauses() -> None:
    """Every garbage collection of the server process longer than GC_LOG_MS, on stderr as
    `gc pause <ms> gen <g> at <monotonic>`: it holds the GIL, so every thread (the event loop
    that reads the stop) waits for it."""
    import gc
    import threading

    started = [0.0]

    def callback(phase: str, info: dict) -> None:
        now = time.monotonic()
        if phase == "start":
            started[0] = now
        elif (ms := 1e3 * (now - started[0])) > GC_LOG_MS:
            print(f"gc pause {ms:.1f} ms gen {info['generation']} at {now:.4f} in "
                  f"{threading.current_thread().name}", file=sys.stderr, flush=True)  # fmt: skip

    gc.callbacks.append(callback)


STALL_MS = 10.0  # the event loop not back for this long: logged with what it was doing
WORKER_LOG_MS = 5.0  # a thread-pool job that took longer than this (wall time) is logged


def _schedstat() -> tuple[int, int]:
    """(ns on a CPU, ns runnable but waiting for one) of the calling thread (Linux schedstat)."""
    try:
        with open("/proc/thread-self/schedstat") as f:
            run, wait, _ = f.read().split()
        return int(run), int(wait)
    except OSError:
        return 0, 0


def _log_worker_jobs() -> None:
    """Every job of the server's thread pool (sync routes and dependencies) longer than
    WORKER_LOG_MS, on stderr as `worker job <wall> ms cpu <ms on a CPU> ms queued <ms runnable
    without a CPU> ms <name> at <monotonic>` (the rest of the wall time it slept: I/O, or
    waiting for the GIL): while it runs Python it holds the GIL that the event loop needs."""
    import functools

    import anyio.to_thread

    original = anyio.to_thread.run_sync

    async def run_sync(func, *args, **kwargs):
        @functools.wraps(func)
        def timed(*a):
            t0, s0 = time.monotonic(), _schedstat()
            try:
                return func(*a)
            finally:
                t1 = time.monotonic()
                if (ms := 1e3 * (t1 - t0)) > WORKER_LOG_MS:
                    s1 = _schedstat()
                    cpu, queued = (1e-6 * (b - a) for a, b in zip(s0, s1, strict=True))
                    inner = getattr(func, "func", func)  # starlette's partial
                    name = getattr(inner, "__qualname__", None) or type(inner).__name__
                    print(f"worker job {ms:.1f} ms cpu {cpu:.1f} ms queued {queued:.1f} ms "
                          f"{name} at {t1:.4f}", file=sys.stderr, flush=True)  # fmt: skip

        return await original(timed, *args, **kwargs)

    anyio.to_thread.run_sync = run_sync


def _watch_stalls() -> None:
    """A thread that logs `loop stall <ms> ms: <stack>` when the event loop has not run a 2 ms
    tick for STALL_MS: where the loop's thread was (a callback running, or waiting in select /
    for the GIL) and what the other threads were doing."""
    import asyncio
    import contextlib
    import threading
    import traceback

    beat = [time.monotonic()]
    main = threading.main_thread().ident

    async def tick() -> None:
        while True:
            beat[0] = time.monotonic()
            await asyncio.sleep(0.002)

    def watch() -> None:
        reported = 0.0
        while True:
            time.sleep(0.005)
            now, last = time.monotonic(), beat[0]
            if now - last > STALL_MS / 1e3 and last != reported:
                reported = last
                names = {t.ident: t.name for t in threading.enumerate()}
                where = []
                for ident, frame in sys._current_frames().items():
                    stack = traceback.extract_stack(frame)[-4:]
                    text = " < ".join(f"{Path(f.filename).name}:{f.lineno} {f.name}"
                                      for f in reversed(stack))  # fmt: skip
                    who = "LOOP" if ident == main else names.get(ident, ident)
                    where.insert(0 if ident == main else len(where), f"[{who}] {text}")
                print(f"loop stall {1e3 * (now - last):.0f} ms at {now:.4f}: " + " | ".join(where),
                      file=sys.stderr, flush=True)  # fmt: skip

    import server.app

    original = server.app.create_app

    def create_app(*args, **kwargs):
        app = original(*args, **kwargs)
        lifespan = app.router.lifespan_context

        @contextlib.asynccontextmanager
        async def with_tick(a):
            task = asyncio.get_running_loop().create_task(tick())
            threading.Thread(target=watch, name="stall-watch", daemon=True).start()
            async with lifespan(a) as state:
                yield state
            task.cancel()

        app.router.lifespan_context = with_tick
        return app

    server.app.create_app = create_app


def _view_in_process() -> None:
    """STOP_TRACE_VIEW_IN_PROCESS=1 (baseline): run_server starts the 3D view in its own
    process, as it did before server/view_process.py (its viz and viser threads then share the
    web server's GIL)."""
    import asyncio

    import server.view_process
    from server.view_commands import ViewCommands

    async def spawn(state, hub, port):
        from server.viser_view import start_view

        commands = ViewCommands(state, asyncio.get_running_loop())
        return await asyncio.to_thread(start_view, "127.0.0.1", port, hub.subscribe, commands)

    server.view_process.spawn = spawn


def install() -> None:
    if os.environ.get("STOP_TRACE_NO_VIEW") == "1":  # experiment: no 3D view at all
        import server.view_process

        async def no_view(state, hub, port):
            return None

        server.view_process.spawn = no_view
    if os.environ.get("STOP_TRACE_VIEW_IN_PROCESS") == "1":
        _view_in_process()
    _log_gc_pauses()
    _log_worker_jobs()
    if os.environ.get("STOP_TRACE_STALLS") == "1":
        _watch_stalls()
    from uvicorn.protocols.http.h11_impl import H11Protocol

    _patch_rx(H11Protocol)
    try:
        from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

        _patch_rx(HttpToolsProtocol)
    except ImportError:  # httptools not installed
        pass
    _patch_asgi()
    _patch_link()
    _select_path()


if __name__ == "__main__":
    install()
    from pipebolt.cli import main

    sys.exit(main(sys.argv[1:]))
