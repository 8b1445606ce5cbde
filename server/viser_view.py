"""The 3D operator view: a viser scene and GUI panel driven by telemetry dicts.

``start_view(host, port, subscribe, commands) -> ViewHandle``

viser binds loopback only; browsers reach it through the API server's ``/view/`` proxy
(server/view_proxy.py), which authenticates them. `pipebolt serve` runs all of this in a
process of its own (server/view_host.py, started by server/view_process.py); tests and the
replay run it in theirs. Every client gets its own GUI
(``ClientHandle.gui``): a standalone page (``/view/``, or viser's port directly) gets the
panel (server/view_panel.py) with the buttons its role allows, the dashboard's embedded view
(``/view/embed/<key>/``) gets none. Each client's camera follows the presets of
server/view_camera.py (close-up of the bolt tip from contact to retract).

Threading: ``subscribe(callback)`` may call the callback from an asyncio task or from a thread
at the telemetry rate; the callback only stores the newest message and appends to the plot ring
buffer under a lock. One "viz" thread owns the scene: at most ``rate_hz`` times a second it
reads the newest message and pushes every change inside one ``server.atomic()`` block, so the
client applies a tick in one frame. Buttons run in viser's thread pool and call ``commands``
(the same guarded functions the REST API uses). In viser 1.1 (its source,
github.com/nerfstudio-project/viser): ``def`` callbacks from the browser run in the server's
``ThreadPoolExecutor`` (``src/viser/_viser.py``), and handle setters may be called from any
thread (``src/viser/infra/_async_message_buffer.py`` queues them with
``call_soon_threadsafe``).

Bandwidth: static geometry (robot meshes, plate, rings, planned spiral) is sent once, on
connect. Per tick only poses, two arrows and the status text change. The travelled path is
chunked (only the last chunk is resent, at ``path_rate_hz``), the plots are decimated and
resent at ``plot_rate_hz``. bench/bench_view.py measures both.

Frames: everything is in the base frame (URDF ``base_link``) at the scene root; the wrench is
drawn in the tool frame (``/tcp``) and the spiral, travelled target and located hole in the
task frame (``/task``), as in docs/conventions.md.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import viser

from controller.config import ControllerConfig
from server.auth import Role
from server.view_camera import FOLLOW_STEP_M, ClientCamera, close_up, overview
from server.view_clients import LOCAL, Ticket, Tickets, ViewClient, connection_path
from server.view_marks import EventMarks
from server.view_panel import Panel, PlotBuffer, status_markdown
from server.view_path import TravelledPath
from server.view_scene import Scene

LOOPBACK = ("127.0.0.1", "localhost", "::1")

Telemetry = dict[str, Any]


class Commands(Protocol):
    def start(self) -> tuple[bool, str]: ...
    def stop(self) -> tuple[bool, str]: ...
    def calibrate(self) -> tuple[bool, str]: ...
    def reset(self) -> tuple[bool, str]: ...


@dataclasses.dataclass(frozen=True)
class ViewConfig:
    rate_hz: float = 30.0  # scene update cap [Hz]
    plot_rate_hz: float = 2.0  # plot resend rate [Hz]
    plot_sample_hz: float = 10.0  # plot samples per second of robot time
    plot_window_s: float = 20.0  # plot history [s of robot time]
    path_rate_hz: float = 10.0  # travelled-path resend rate [Hz]
    path_spacing_m: float = 0.3e-3  # a new path point after this much tip travel [m]
    path_chunk: int = 100  # segments per path node
    path_max_segments: int = 3000  # older chunks are dropped beyond this
    force_scale_mm_per_N: float = 5.0
    torque_scale_mm_per_Nm: float = 200.0
    hole_radius_m: float = 7.0e-3  # drawn ring: M12 countersink
    plate_size_m: float = 0.12
    plate_thickness_m: float = 0.01
    stale_s: float = 1.0  # no telemetry for this long: "no telemetry"


class ViewHandle:
    """The running view. ``update_times`` holds the wall time of each scene update.

    ``scene`` (server/view_scene.py), ``panel`` (server/view_panel.py) and ``path``
    (server/view_path.py) hold the viser handles; this class owns the threads.
    ``commands`` None: panels without command buttons (a replay). ``before_tick(now)``, when
    set, runs on the viz thread at the top of every tick (a replay feeds its frame there, and
    rebuilds the path and the plots after a seek: the viz thread owns the scene).
    """

    def __init__(
        self,
        server: viser.ViserServer,
        subscribe: Callable[[Callable[[Telemetry], None]], Any],
        commands: Commands | None,
        config: ControllerConfig,
        urdf_path: Path,
        view: ViewConfig,
        tickets: Tickets | None = None,
    ) -> None:
        self.server = server
        self.port = server.get_port()
        self.commands = commands
        self.cfg = view
        self.update_count = 0
        self.update_times: deque[float] = deque(maxlen=4096)
        self.messages_received = 0
        self.status_text = "**state** -"
        self._lock = threading.Lock()
        self._latest: Telemetry | None = None
        self._latest_wall = 0.0
        self._seen = 0
        self._plot = PlotBuffer(view.plot_sample_hz, view.plot_window_s)
        self._plot_sent = -1
        self._stop = threading.Event()
        self.before_tick: Callable[[float], None] | None = None

        self.scene = Scene(server, config, urdf_path, view)
        self.path = TravelledPath(server, view)
        self.marks = EventMarks(server)  # fasten mode: the click and the re-grips
        self.hole_normal = np.asarray(config.task.hole_normal_base, dtype=float)
        cam = server.initial_camera
        self.overview = overview(cam.position, cam.look_at)
        self.scales = [float(view.force_scale_mm_per_N), float(view.torque_scale_mm_per_Nm)]
        self.tickets = tickets if tickets is not None else Tickets()
        self.clients: dict[int, ViewClient] = {}
        self._clients_lock = threading.Lock()
        self._plot_columns: np.ndarray | None = None
        server.gui.configure_theme(show_share_button=False, show_logo=False, titlebar_content=None)
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        self._next_plot = 0.0
        self._thread = threading.Thread(target=self._run, name="viser-view", daemon=True)
        self._thread.start()
        self._unsubscribe = subscribe(self._on_telemetry)

    # ---- intake: any thread or the event loop; cheap ------------------------------------
    def _on_telemetry(self, msg: Telemetry) -> None:
        if self._stop.is_set():
            return
        with self._lock:
            self._latest = msg
            self._latest_wall = time.monotonic()
            self.messages_received += 1
            wrench = msg.get("wrench")
            if wrench is not None and msg.get("t") is not None:
                self._plot.add(float(msg["t"]), wrench)

    # ---- clients: a panel for standalone ones, a camera for each ------------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        ticket = self.tickets.lookup(connection_path(self.server, client.client_id)) or LOCAL
        entry = ViewClient(client, ticket, ClientCamera())
        if ticket.kind == "standalone":
            entry.panel = self.attach_panel(
                client.gui,
                ticket.role,
                lambda preset: self.pick_camera(client.client_id, preset),
                commands=self._commands_for(ticket),
            )
            entry.panel.set_status(self.status_text)
            if self._plot_columns is not None:
                entry.panel.set_plots(self._plot_columns)
        else:  # the dashboard's iframe: scene only, the dashboard has the buttons and plots;
            client.gui.main_panel.minimize()  # viser's own tools (scene tree, ...) folded away
        with self._clients_lock:
            self.clients[client.client_id] = entry

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._clients_lock:
            self.clients.pop(client.client_id, None)

    def _commands_for(self, ticket: Ticket) -> Commands | None:
        """The commands of one client's panel: bound to its ticket (who clicked, for the audit)
        when ``commands`` can be (``for_client``), else shared."""
        for_client = getattr(self.commands, "for_client", None)
        return for_client(ticket) if for_client is not None else self.commands

    def attach_panel(
        self,
        gui: Any,
        role: Role = Role.ENGINEER,
        on_camera: Callable[[str], None] | None = None,
        commands: Commands | None = None,
    ) -> Panel:
        """A command/status/plot panel on ``gui`` (a client's, or the server's in tests);
        commands: this panel's (default: the view's)."""
        return Panel(
            gui, self.server, commands if commands is not None else self.commands, self.cfg,
            role=role, on_camera=on_camera, scales=self.scales,
        )  # fmt: skip

    def client_list(self) -> list[ViewClient]:
        with self._clients_lock:
            return list(self.clients.values())

    def pick_camera(self, client_id: int | None, preset: str, *, key: str | None = None) -> int:
        """Pick a camera preset ("auto", "overview", "close_up") for one client (by id, or all
        clients of a page key); applied on the next tick. Returns how many clients it reached."""
        n = 0
        for entry in self.client_list():
            if entry.client.client_id == client_id or (key and entry.ticket.key == key):
                entry.camera.pick(preset)
                n += 1
        return n

    def _update_cameras(self, msg: Telemetry) -> None:
        tip = msg.get("tool_position")
        state, phase = msg.get("state"), msg.get("phase")
        for entry in self.client_list():
            cam, camera = entry.camera, entry.client.camera
            wanted = cam.wanted(state, phase)
            if wanted == "close_up" and tip is None:
                wanted = "overview"
            if wanted != cam.shown:
                preset = self.overview if wanted == "overview" else close_up(tip, self.hole_normal)
                camera.up_direction = preset.up
                camera.position = preset.position
                camera.look_at = preset.look_at
                camera.fov = preset.fov_rad
                cam.shown, cam.tip = wanted, np.asarray(tip, dtype=float) if tip else None
            elif wanted == "close_up" and cam.tip is not None:
                delta = np.asarray(tip, dtype=float) - cam.tip
                if float(np.linalg.norm(delta)) >= FOLLOW_STEP_M:
                    camera.position = camera.position + delta  # moves look_at with it
                    cam.tip = cam.tip + delta
            if entry.panel is not None:
                entry.panel.show_camera(cam.mode, cam.shown)

    # ---- the viz thread -------------------------------------------------------------------------
    def _run(self) -> None:
        period = 1.0 / self.cfg.rate_hz
        next_tick = time.monotonic()
        while not self._stop.is_set():
            next_tick += period
            try:
                self._tick(time.monotonic())
            except Exception as exc:  # keep the view alive; show what went wrong
                panels = [e.panel for e in self.client_list() if e.panel is not None]
                self._set_status(f"**view error** `{type(exc).__name__}: {exc}`", panels)
            delay = next_tick - time.monotonic()
            if delay < 0:
                next_tick = time.monotonic()
            elif self._stop.wait(delay):
                break

    def replace_plot(self, t: np.ndarray, wrench: np.ndarray) -> None:
        """Refill the plot history with samples t (n,) [s], wrench (n, 6) (a replay's seek)."""
        with self._lock:
            self._plot.clear()
            for ti, w in zip(t, wrench, strict=True):
                self._plot.add(float(ti), w)

    def _tick(self, now: float) -> None:
        if self.before_tick is not None:
            self.before_tick(now)
        with self._lock:
            msg, wall, n = self._latest, self._latest_wall, self.messages_received
            plot = self._plot.columns() if self._plot.version != self._plot_sent else None
            plot_version = self._plot.version
        panels = [e.panel for e in self.client_list() if e.panel is not None]
        if msg is None or n == self._seen:
            if msg is None or now - wall > self.cfg.stale_s:
                self._set_status("**no telemetry**", panels)
            return
        self._seen = n
        with self.server.atomic():
            self.scene.update_robot(msg, self.scales[0], self.scales[1])
            self.scene.update_task(msg)
            self.path.update(msg, now)
            self.marks.update(msg)
            self._set_status(status_markdown(msg), panels)
            if plot is not None and now >= self._next_plot:
                self._next_plot = now + 1.0 / self.cfg.plot_rate_hz
                self._plot_sent = plot_version
                self._plot_columns = plot
                for panel in panels:
                    panel.set_plots(plot)
            self._update_cameras(msg)
        self.update_count += 1
        self.update_times.append(now)

    def _set_status(self, text: str, panels: list[Panel]) -> None:
        self.status_text = text
        for panel in panels:
            panel.set_status(text)

    # ---- lifecycle ---------------------------------------------------------------------
    def stop(self) -> None:
        """Stop the viz thread and the server; the port is free when this returns."""
        if self._stop.is_set():
            return
        self._stop.set()
        if callable(self._unsubscribe):
            self._unsubscribe()
        self._thread.join(timeout=2.0)
        self.server.stop()


def start_view(
    host: str = "127.0.0.1",
    port: int = 8080,
    subscribe: Callable[[Callable[[Telemetry], None]], Any] | None = None,
    commands: Commands | None = None,
    *,
    config: ControllerConfig | None = None,
    urdf_path: str | Path | None = None,
    view: ViewConfig = ViewConfig(),
    tickets: Tickets | None = None,
) -> ViewHandle:
    """Start the viser server on the loopback host:port (0: ephemeral) and the viz thread.

    subscribe(callback) registers ``callback(telemetry_dict)``; if it returns a callable, that
    is called on stop() to unregister. commands: start/stop/calibrate/reset -> (ok, message),
    and optionally ``for_client(ticket)`` -> such commands for one client's panel (who clicked).
    tickets: the proxy's signed tickets (server/view_clients.py; default: a new secret).
    Raises RuntimeError if the port is taken (viser would silently move to the next one).
    """
    if subscribe is None or commands is None:
        raise TypeError("start_view needs subscribe and commands")
    if host not in LOOPBACK:
        raise ValueError(
            f"viser host {host!r}: the 3D view binds loopback only ({', '.join(LOOPBACK)}); "
            "remote browsers reach it through the API server's /view/ (server/view_proxy.py)"
        )
    if config is None:
        from pipebolt.settings import load_config

        config = load_config().controller
    if urdf_path is None:
        from pipebolt.settings import resolve

        urdf_path = resolve(config.robot.dir) / "robot.urdf"
    server = viser.ViserServer(host=host, port=port, label="pipebolt", verbose=False)
    if port != 0 and server.get_port() != port:
        got = server.get_port()
        server.stop()
        raise RuntimeError(f"viser port {port} on {host} is taken (viser moved to {got})")
    try:
        return ViewHandle(server, subscribe, commands, config, Path(urdf_path), view, tickets)
    except Exception:
        server.stop()
        raise
