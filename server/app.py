"""The FastAPI app (factory with a lifespan) and `run_server`, which also starts the 3D view
(in a process of its own, server/view_process.py).

The lifespan owns the controller link: it keeps (re)connecting in the background, so the API
starts, and answers 503 with the reason, while the controller is down; and it feeds the link's
telemetry into the `TelemetryHub` that the websocket clients and the 3D view read.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib.util
import logging
import sys
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

from pipebolt.jsonsafe import json_safe
from pipebolt.pacing import SERVER_FIFO, new_threads_normal, raise_thread_fifo, raise_thread_nice
from pipebolt.tokens_file import TokensFile
from server import answers, memtrace, view_proxy
from server.audit import AuditLog
from server.audit_middleware import AuditMiddleware
from server.auth import ForbiddenError, document_roles
from server.commands import Commands, ControllerRefused, ControllerUnreachable
from server.credentials import Credentials
from server.fast_stop import FastStop
from server.hub import TelemetryHub
from server.lease import LeaseForwarder, audit_link_event
from server.malloc_arenas import limit_arenas
from server.metrics import make_registry
from server.routes import audit as audit_route
from server.routes import config, control, gains, lease, metrics, runs, session, status, telemetry
from server.settings import API_VERSION, ServerSettings
from server.tls import TlsFiles
from server.view_commands import ViewCommands

log = logging.getLogger("pipebolt.server")
WEB_DIR = Path(__file__).resolve().parent.parent / "web"
PREFIX = "/api/v1"
StartView = Callable[..., Any]
SpawnView = Callable[[Any, TelemetryHub, int], Awaitable[Any]]
SWITCH_INTERVAL_S = 5e-4


def create_app(
    settings: ServerSettings,
    link: Any = None,
    runstore: Any = None,
    *,
    start_view: StartView | None = None,
    spawn_view: SpawnView | None = None,
    host: str = "127.0.0.1",
    opcua: Any = None,
    start_foxglove: Callable[[Any], Any] | None = None,
) -> FastAPI:
    """The API. link: a pipebolt.link.LinkClient-like object (default: one to
    settings.link_url); runstore: a pipebolt.runstore.RunStore (default: settings.runs_db,
    opened on first use); spawn_view: server.view_process.spawn, the 3D view in a process of
    its own (run_server's); start_view: server.viser_view.start_view, the 3D view in this
    process (tests, bench/bench_view.py), started in the lifespan (not both);
    opcua: a server.opcua.OpcUaSettings: also serve OPC UA (docs/opcua.md) while the app runs;
    start_foxglove(subscribe) -> handle with stop(): the live Foxglove sink
    (server.foxglove_live.start_live), started in the lifespan."""
    env_token = settings.token.get_secret_value() if settings.token else None
    credentials = Credentials(settings.tokens_file, env_token)  # TokensFileError if invalid
    if credentials.count == 0:
        raise ValueError(
            f"no tokens: {settings.tokens_file} has none and settings.token is not set; "
            "add one with `pipebolt token add NAME --role R` or use settings.with_token()"
        )
    opener = _RunStoreOpener(settings, runstore)
    audit = AuditLog(settings.runs_db)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        the_link = link if link is not None else _default_link(settings.link_url)
        hub = TelemetryHub()
        commands = Commands(the_link, settings.request_timeout_s, settings.stop_timeout_s)
        app.state.link, app.state.hub, app.state.commands = the_link, hub, commands
        forwarder.bind(asyncio.get_running_loop(), the_link)
        tasks = [asyncio.create_task(_keep_connected(the_link, settings.reconnect_s, hub))]
        tasks += [asyncio.create_task(_feed(the_link, hub, app.state))]
        view = None
        if spawn_view is not None:  # its own process, loopback only: browsers use /view/
            view = await spawn_view(app.state, hub, settings.viser_port)
        elif start_view is not None:
            view_commands = ViewCommands(app.state, asyncio.get_running_loop())
            view = await asyncio.to_thread(
                start_view, "127.0.0.1", settings.viser_port, hub.subscribe, view_commands
            )
        app.state.view = view
        app.state.opcua = None
        if opcua is not None:
            from server.opcua import start_opcua

            app.state.opcua = await start_opcua(opcua, app.state)
        foxglove = None
        if start_foxglove is not None:
            foxglove = await asyncio.to_thread(start_foxglove, hub.subscribe)
        app.state.foxglove = foxglove
        try:
            yield
        finally:
            if foxglove is not None:
                await asyncio.to_thread(foxglove.stop)
            if app.state.opcua is not None:
                from server.opcua import stop_opcua

                await stop_opcua(app.state.opcua)
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            forwarder.bind(None, None)
            with contextlib.suppress(Exception):
                await the_link.close()
            await view_proxy.close(app)
            if hasattr(view, "aclose"):
                await view.aclose()
            elif view is not None:
                await asyncio.to_thread(view.stop)
            opener.close()
            await asyncio.to_thread(audit.close)

    app = FastAPI(
        title="pipebolt",
        version=API_VERSION,
        summary="Operator API of the pipebolt bolt-fastening robot",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.open_runstore = opener
    app.state.credentials, app.state.audit = credentials, audit
    app.state.metrics, app.state.metrics_registry = make_registry()  # GET /metrics
    forwarder = LeaseForwarder()  # the operator-link lease (server/lease.py)
    app.state.renew_lease = forwarder  # tests may replace the hook
    routers = (status, control, lease, gains, runs, telemetry, config, session, audit_route)
    for module in routers:
        app.include_router(module.router, prefix=PREFIX)
    app.include_router(view_proxy.router, prefix=PREFIX)
    app.include_router(view_proxy.pages)
    app.include_router(metrics.router)  # /metrics, Prometheus' usual path
    document_roles(app)
    app.add_middleware(FastStop, path=f"{PREFIX}/stop")  # before routing and deps
    app.add_middleware(AuditMiddleware)  # added last: outermost, it sees the fast stop too
    app.add_exception_handler(ForbiddenError, _forbidden)
    app.add_exception_handler(ControllerUnreachable, _unreachable)
    app.add_exception_handler(ControllerRefused, _refused)
    app.add_exception_handler(RequestValidationError, _invalid)
    if WEB_DIR.is_dir():
        app.mount("/", StaticFiles(directory=WEB_DIR, html=True), name="web")
    return app


def _default_link(url: str) -> Any:
    from pipebolt.link import LinkClient

    return LinkClient(url)


class _RunStoreOpener:
    """Open the run database on first use (it may not exist when the server starts)."""

    def __init__(self, settings: ServerSettings, runstore: Any) -> None:
        self._settings, self._store, self._owned = settings, runstore, False

    @property
    def is_open(self) -> bool:
        return self._store is not None

    def __call__(self) -> Any:
        if self._store is None:
            from pipebolt.runstore import RunStore

            self._store, self._owned = RunStore(self._settings.runs_db), True
        return self._store

    def close(self) -> None:
        if self._owned:
            self._store.close()
            self._store, self._owned = None, False


async def _keep_connected(link: Any, retry_s: float, hub: TelemetryHub) -> None:
    """Connect, and reconnect whenever the link drops; tell the websocket clients."""
    was_up = False
    while True:
        if not link.connected:
            if was_up:
                hub.publish({"type": "event", "kind": "link_down", "reason": link.last_error})
            was_up = False
            with contextlib.suppress(Exception):
                await link.connect()
            if link.connected:
                log.info("controller link up")
                hub.publish({"type": "event", "kind": "link_up"})
        was_up = link.connected
        await asyncio.sleep(retry_s)


async def _feed(link: Any, hub: TelemetryHub, state: Any = None) -> None:
    """Move every message the link receives (telemetry, events) into the hub; the operator
    link's events also into the audit log (when the app has one)."""
    while True:
        msg = await link.next_message()
        hub.publish(msg)
        if msg.get("type") == "event":
            audit_link_event(state, msg)
            if hasattr(state, "metrics"):
                state.metrics.observe(msg)


async def _forbidden(request: Request, exc: Exception) -> JSONResponse:
    """403 naming the role the route needs and the caller's."""
    assert isinstance(exc, ForbiddenError)
    body = {"detail": str(exc), "needed_role": exc.needed.label, "role": exc.who.role.label}
    return JSONResponse(body, status_code=403)


async def _unreachable(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ControllerUnreachable)
    return answers.unreachable(exc)


async def _refused(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ControllerRefused)
    return answers.refused(exc)


async def _invalid(request: Request, exc: Exception) -> JSONResponse:
    """FastAPI's 422 body, with NaN/inf inputs written as null (JSON has no NaN)."""
    assert isinstance(exc, RequestValidationError)
    return JSONResponse({"detail": json_safe(jsonable_encoder(exc.errors()))}, status_code=422)


def run_server(
    host: str = "127.0.0.1",
    api_port: int = 8000,
    viser_port: int = 8080,
    link_url: str | None = None,
    data_dir: str | Path | None = None,
    token: str | None = None,
    *,
    protect_reads: bool | None = None,
    open_metrics: bool | None = None,
    tls: TlsFiles | None = None,
    opcua: Any = None,
    foxglove: tuple[str, int] | None = None,
) -> None:
    """Serve the API, the dashboard and the 3D view (/view/) on host:api_port until interrupted;
    viser itself listens on 127.0.0.1:viser_port (0: any free port). With `tls` (checked
    before, server/tls.py) uvicorn serves HTTPS/WSS. Arguments given here override the
    PIPEBOLT_* environment; without a token and without tokens in <data_dir>/tokens.json, one
    is generated and printed."""
    import uvicorn

    # A stop request waits for the event loop: it must get the GIL back from the other threads
    # of this process (thread pools, the audit writer, OPC UA's, Foxglove's) within 0.5 ms, not
    # the default 5 ms, and the CPU before the rest of a busy machine. All the server's threads
    # get the same priority (they inherit it): a GIL held by a thread of lower priority would
    # wait for a CPU itself. The 3D view runs in its own process (server/view_process.py) at
    # normal priority. bench/bench_stop_latency.py measures both.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    log.debug("web server threads: %s", raise_thread_nice())
    memtrace.install_from_env()  # PIPEBOLT_MEMTRACE=1: tracemalloc, SIGUSR1 (server/memtrace.py)
    log.debug("web server memory: %s", limit_arenas())  # before the thread pools start
    overrides: dict[str, Any] = {"viser_port": viser_port}
    for key, value in (("link_url", link_url), ("data_dir", data_dir), ("token", token)):
        if value is not None:
            overrides[key] = value
    if protect_reads is not None:
        overrides["protect_reads"] = protect_reads
    if open_metrics:
        overrides["open_metrics"] = True
    settings = ServerSettings(**overrides)
    if not TokensFile(settings.tokens_file).load():  # nothing else to log in with
        settings, generated = settings.with_token()
        if generated:
            print(f"pipebolt server token: {settings.token.get_secret_value()}", flush=True)
    spawn_view = None
    if importlib.util.find_spec("viser") is not None:
        from server.view_process import spawn as spawn_view
    start_foxglove = None
    if foxglove is not None:  # (host, port): the live Foxglove WebSocket sink
        from server.foxglove_live import start_live

        start_foxglove = start_live(*foxglove)
        print(f"pipebolt Foxglove live on ws://{foxglove[0]}:{foxglove[1]}", flush=True)
    app = create_app(
        settings, spawn_view=spawn_view, host=host, start_foxglove=start_foxglove, opcua=opcua
    )
    scheme = "https" if tls is not None else "http"
    base = f"{scheme}://{host}:{api_port}"
    print(f"pipebolt API on {base}{PREFIX} (docs /docs)", flush=True)
    print(f"pipebolt dashboard on {base}/, 3D view on {base}/view/", flush=True)
    if opcua is not None:
        print(f"pipebolt OPC UA on {opcua.endpoint} (Basic256Sha256; docs/opcua.md)", flush=True)
    ssl = {} if tls is None else {"ssl_certfile": str(tls.cert), "ssl_keyfile": str(tls.key)}
    # The event loop reads the stop requests and writes them on the link: real-time below the
    # controller's link thread where permitted, so that a busy machine's processes cannot keep
    # it from the CPU (it blocks in epoll between requests); every thread started from here on
    # (the thread pools, viser's, the 3D view's) runs normal, at the nice value above.
    new_threads_normal()
    log.debug("web server event loop: %s", raise_thread_fifo(SERVER_FIFO))
    uvicorn.run(app, host=host, port=api_port, log_level="warning", **ssl)
