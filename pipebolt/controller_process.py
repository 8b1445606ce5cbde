"""The controller process: a Session (the real-time loop) behind the link's websocket server.

    python -m pipebolt.controller_process --link-port P --data-dir D --config C
        [--backend sim|ethercat --ifname IF --ethercat-config PATH]

No web code here (no FastAPI, viser or uvicorn). Prints one JSON line `{"event": "ready", ...}`
on stdout once the link listens. SIGTERM / SIGINT: stop the arm (hold), close the open run's
record, exit 0. A link client that disappears changes nothing: the arm keeps doing what it
does and the run is recorded as usual.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import signal
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from controller.errors import PipeboltError

from .backend_factory import add_backend_options, backend_options
from .link import DEFAULT_TELEMETRY_HZ, LinkServer
from .link_options import add_link_options, with_link_options
from .logs import add_log_level_option, configure
from .pacing import normal_thread_priority, raise_thread_fifo
from .session import Session
from .settings import DEFAULT_CONFIG, AppConfig, load_config

log = logging.getLogger("pipebolt.controller")


def load_app(path: Path) -> AppConfig:
    """A TOML config file, or a JSON dump of an AppConfig (what `pipebolt demo` passes)."""
    if path.suffix == ".json":
        return AppConfig.model_validate_json(path.read_text())
    return load_config(path)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m pipebolt.controller_process", description=__doc__)
    p.add_argument("--link-port", type=int, default=0, help="websocket port (0: any free one)")
    p.add_argument("--host", default="127.0.0.1", help="link address (keep it local)")
    p.add_argument("--data-dir", type=Path, default=Path("var"), help="gains.json, runs.sqlite")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="TOML (or AppConfig JSON)")
    add_backend_options(p)
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="robot time per wall time (1: real time; 0: as fast as possible)",
    )
    p.add_argument("--telemetry-hz", type=float, default=DEFAULT_TELEMETRY_HZ)
    p.add_argument(
        "--operator-link",
        action="store_true",
        help="operators reach it over a network (pipebolt serve): arm the link watchdog "
        "(controller.operator_link: link_timeout_s, on_link_loss) while a run moves the arm",
    )
    add_link_options(p)
    p.add_argument(
        "--exit-with-parent",
        action="store_true",
        help="stop and exit (as on SIGTERM) when the parent process dies (pipebolt serve)",
    )
    add_log_level_option(p)
    return p.parse_args(argv)


async def watch_parent(done: asyncio.Event, period_s: float = 0.5) -> None:
    """Set `done` once the parent is gone (we were re-parented): nobody could stop us then."""
    parent = os.getppid()
    while not done.is_set():
        if os.getppid() != parent:
            log.warning("parent process gone; stopping")
            done.set()
        await asyncio.sleep(period_s)


async def serve(
    session: Session, host: str, port: int, telemetry_hz: float, exit_with_parent: bool = False
) -> None:
    # it reads the stop frames and shares the GIL with the loop: real-time below the loop where
    # permitted (pacing.raise_thread_fifo); the slow commands' worker threads stay normal
    loop = asyncio.get_running_loop()
    loop.set_default_executor(ThreadPoolExecutor(initializer=normal_thread_priority))
    log.debug("link thread: %s", raise_thread_fifo())
    link = LinkServer(session, host, port, telemetry_hz)
    port = await link.start()
    print(json.dumps({"event": "ready", "link_port": port, "pid": os.getpid()}), flush=True)
    done = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, done.set)
    watcher = asyncio.create_task(watch_parent(done)) if exit_with_parent else None
    await done.wait()
    if watcher is not None:
        watcher.cancel()
    session.stop()  # first, before anything slower
    await link.close()


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    configure(args.log_level)
    try:
        app = with_link_options(load_app(args.config), args)
        session = Session(
            app,
            args.data_dir,
            speed=None if args.speed <= 0 else args.speed,
            telemetry_hz=args.telemetry_hz,
            backend=args.backend,
            backend_opts=backend_options(args),
            operator_link=args.operator_link,
        )
    except (PipeboltError, ValueError, OSError) as exc:
        log.error("%s", exc)
        return 2
    session.open()
    try:
        asyncio.run(
            serve(session, args.host, args.link_port, args.telemetry_hz, args.exit_with_parent)
        )
    except OSError as exc:
        log.error("cannot listen on %s:%s: %s", args.host, args.link_port, exc)
        session.close()
        return 2
    session.close()  # stop, hold, write the open run's record
    print(json.dumps({"event": "exit", "status": session.status()["state"]}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
