"""`pipebolt serve`: the controller process (real-time loop, link) and the web server process
(REST API, dashboard, 3D view), started together and stopped together."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

from controller.errors import ConfigError

from .backend_factory import add_backend_options, backend_argv, backend_options
from .link import request_sync, wait_ready
from .link_options import add_link_options, link_argv
from .logs import current_level
from .settings import DEFAULT_CONFIG
from .tokens_file import TokensFile

log = logging.getLogger("pipebolt.serve")


def register(sub) -> None:
    p = sub.add_parser("serve", help="run the controller and the operator console (API, 3D view)")
    add_backend_options(p)
    p.add_argument("--host", default="127.0.0.1", help="address of the API and the 3D view")
    p.add_argument("--api-port", type=int, default=8000, help="REST API and dashboard port")
    p.add_argument(
        "--viser-port", type=int, default=8080, help="viser's own port, on 127.0.0.1 (0: any)"
    )
    add_tls_options(p)
    p.add_argument("--data-dir", type=Path, default=Path("var"), help="gains.json, runs.sqlite")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="configuration file")
    add_link_options(p)
    p.add_argument(
        "--token",
        default=None,
        help="the engineer token, named 'engineer' (default: $PIPEBOLT_TOKEN; generated when "
        "neither it nor tokens.json gives one); more tokens: pipebolt token add",
    )
    p.add_argument(
        "--open-reads",
        action="store_true",
        help="status, runs, telemetry and the 3D view without a token (a trusted network only; "
        "commands still need one). Same as PIPEBOLT_PROTECT_READS=false",
    )
    add_opcua_options(p)
    p.add_argument(
        "--open-metrics",
        action="store_true",
        help="GET /metrics (Prometheus) without a token (a trusted network only). Same as "
        "PIPEBOLT_OPEN_METRICS=true",
    )
    add_foxglove_options(p)
    p.set_defaults(func=run)


def add_opcua_options(p) -> None:
    """--opcua and its options (server/opcua/, docs/opcua.md)."""
    p.add_argument(
        "--opcua",
        action="store_true",
        help="also serve OPC UA (Basic256Sha256; users: token name / token; docs/opcua.md)",
    )
    p.add_argument("--opcua-port", type=int, default=4840, help="OPC UA TCP port")
    p.add_argument(
        "--opcua-host", default=None, help="address the OPC UA server listens on (default: --host)"
    )
    p.add_argument(
        "--opcua-anonymous-viewer",
        action="store_true",
        help="also accept anonymous OPC UA sessions, read-only (no method)",
    )
    p.add_argument(
        "--opcua-trust-dir",
        type=Path,
        default=None,
        help="folder of trusted OPC UA client certificates (.der/.pem): only those clients "
        "may open a session (default: any client certificate; the users decide)",
    )


def opcua_settings(args):
    """server.opcua.OpcUaSettings of the options, or None without --opcua."""
    if not getattr(args, "opcua", False):
        return None
    from server.opcua.settings import OpcUaSettings

    return OpcUaSettings(
        host=args.opcua_host or args.host,
        port=args.opcua_port,
        anonymous_viewer=args.opcua_anonymous_viewer,
        trusted_clients=args.opcua_trust_dir,
    )


def add_foxglove_options(p) -> None:
    """--foxglove-port/--foxglove-host: the live Foxglove WebSocket sink (docs/mcap.md)."""
    p.add_argument(
        "--foxglove-port",
        type=int,
        default=None,
        help="also serve the live telemetry to Foxglove on this WebSocket port (default: off)",
    )
    p.add_argument(
        "--foxglove-host",
        default="127.0.0.1",
        help="address of --foxglove-port (default loopback; it has no authentication)",
    )


def add_tls_options(p) -> None:
    """--tls-cert/--tls-key (serve, and demo's console)."""
    p.add_argument("--tls-cert", type=Path, default=None, help="PEM certificate: serve HTTPS/WSS")
    p.add_argument("--tls-key", type=Path, default=None, help="PEM private key of --tls-cert")


def port_in_use(host: str, port: int) -> bool:
    """Bind test, with SO_REUSEADDR as uvicorn and viser bind (TIME_WAIT is not 'in use')."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return True
    return False


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def check_ports(host: str, ports: dict[str, int]) -> str | None:
    """The first problem with the ports (option name -> port), or None."""
    for option, port in ports.items():
        if port_in_use(host, port):
            return f"port {port} is already in use on {host}; choose another with {option}"
    return None


def load_run_server():
    """server.app.run_server, or a clear error while the server part is missing."""
    try:
        from server.app import run_server
    except ImportError as exc:
        raise SystemExit(f"pipebolt serve: the web server is not available ({exc})") from None
    return run_server


class ControllerProcess:
    """The controller as a child process (same python), on link port `port`."""

    def __init__(
        self,
        data_dir: Path,
        config: Path,
        port: int,
        backend: str = "sim",
        backend_opts: dict | None = None,
        link_opts: list[str] | None = None,
    ):
        self.port = port
        self.url = f"ws://127.0.0.1:{port}"
        cmd = [
            sys.executable,
            "-m",
            "pipebolt.controller_process",
            "--link-port",
            str(port),
            "--data-dir",
            str(data_dir),
            "--config",
            str(config),
            *backend_argv(backend, backend_opts or {}),
            "--exit-with-parent",  # never an orphan holding the arm after we die
            "--operator-link",  # the operators' clients reach it over the network: watch them
            *(link_opts or []),
            "--log-level",
            current_level(),  # what `pipebolt --log-level` configured in this process
        ]
        # its own process group: Ctrl-C reaches the parent only, which stops the child in order
        self.proc = subprocess.Popen(cmd, start_new_session=True)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def wait_ready(self, timeout: float = 30.0) -> dict:
        try:
            return wait_ready(self.url, timeout, self.alive)
        except TimeoutError:
            if not self.alive():
                raise SystemExit(
                    f"pipebolt: the controller exited with code {self.proc.returncode}"
                ) from None
            raise

    def shutdown(self, timeout: float = 10.0) -> int:
        """Stop the arm over the link, then SIGTERM (it records the open run), then wait."""
        if self.alive():
            with contextlib.suppress(ConnectionError, TimeoutError, OSError):
                request_sync(self.url, "stop", timeout=1.0)
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


MIN_TOKEN_CHARS = 8  # server.settings.ServerSettings.token


def serve(args, config: Path, on_ready=None) -> int:
    """Check ports, start the controller, run the server until interrupted, stop both."""
    host = args.host
    problem = check_ports(host, {"--api-port": args.api_port})
    if problem is None and args.viser_port != 0:  # viser binds loopback, whatever --host says
        problem = check_ports("127.0.0.1", {"--viser-port": args.viser_port})
    try:
        opcua = opcua_settings(args)
    except ValueError as exc:  # pydantic: the port out of range
        log.error("--opcua-port / --opcua-host: %s", exc)
        return 2
    if problem is None and opcua is not None:
        problem = check_ports(opcua.host, {"--opcua-port": opcua.port})
    foxglove_port = getattr(args, "foxglove_port", None)
    foxglove = None if foxglove_port is None else (args.foxglove_host, foxglove_port)
    if problem is None and foxglove is not None and foxglove_port != 0:
        problem = check_ports(foxglove[0], {"--foxglove-port": foxglove_port})
    if problem:
        log.error("%s", problem)
        return 2
    from server.tls import TlsError, check_tls

    try:
        tls = check_tls(getattr(args, "tls_cert", None), getattr(args, "tls_key", None))
    except TlsError as exc:
        log.error("%s", exc)
        return 2
    token = args.token or os.environ.get("PIPEBOLT_TOKEN")
    if token is not None and len(token) < MIN_TOKEN_CHARS:
        log.error(
            "the API token has %d characters; use at least %d (--token or $PIPEBOLT_TOKEN), "
            "or leave it unset to have one generated",
            len(token),
            MIN_TOKEN_CHARS,
        )
        return 2
    try:
        backend_opts = backend_options(args)
        TokensFile.in_dir(args.data_dir).load()  # an invalid credentials file: refuse to start
    except ConfigError as exc:  # TokensFileError: `<file>: what is wrong: what is allowed`
        log.error("%s", exc)
        return 2
    run_server = load_run_server()
    args.data_dir.mkdir(parents=True, exist_ok=True)
    ctl = ControllerProcess(
        args.data_dir, config, free_port(), args.backend, backend_opts, link_argv(args)
    )
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        status = ctl.wait_ready()
        print(
            f"pipebolt: controller ready on {ctl.url} (state {status['state']}, "
            f"pid {ctl.proc.pid})",
            flush=True,
        )
        if on_ready is not None:
            on_ready(ctl)
        open_reads = getattr(args, "open_reads", False)
        run_server(
            host,
            args.api_port,
            args.viser_port,
            ctl.url,
            str(args.data_dir),
            args.token,
            protect_reads=False if open_reads else None,
            open_metrics=getattr(args, "open_metrics", False),
            tls=tls,
            opcua=opcua,
            foxglove=foxglove,
        )
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        code = ctl.shutdown()
        print(f"pipebolt: controller stopped (exit {code})", flush=True)
    return 0


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def run(args) -> int:
    return serve(args, args.config)


def write_app_config(app, data_dir: Path) -> Path:
    """The validated AppConfig as JSON for the controller process (keeps CLI overrides)."""
    path = data_dir / f"config-{os.getpid()}.json"
    path.write_text(json.dumps(app.model_dump(), indent=2) + "\n")
    return path
