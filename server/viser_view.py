"""The 3D operator view: a viser scene and GUI panel driven by telemetry dicts.

``start_view(host, port, subscribe, commands) -> ViewHandle``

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
import math
import threading
import time
import xml.etree.ElementTree as ET
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import trimesh
import viser
import viser.transforms as vtf
from viser.extras import ViserUrdf

from controller.config import ControllerConfig
from controller.spiral import ConstantSpeedSpiral, planned_path
from controller.task import hole_frame

Telemetry = dict[str, Any]

FORCE_RGB = (220, 30, 30)
TORQUE_RGB = (30, 60, 220)
NOMINAL_RGB = (20, 20, 20)
LOCATED_RGB = (20, 190, 60)
PLANNED_RGB = (0, 170, 230)
TRAVELLED_RGB = (255, 140, 0)
AXIS_STROKES = ("#d62728", "#2ca02c", "#1f77b4")  # x, y, z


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


def _urdf_joint_order(urdf_path: Path) -> list[str]:
    """Movable joints in file order: the telemetry's q order (docs/conventions.md)."""
    root = ET.parse(urdf_path).getroot()
    return [j.get("name") for j in root.iter("joint") if j.get("type") not in ("fixed", None)]


def _ring(r_in: float, r_out: float, height: float) -> trimesh.Trimesh:
    return trimesh.creation.annulus(r_min=r_in, r_max=r_out, height=height, sections=48)


def _wxyz(rot: np.ndarray) -> np.ndarray:
    return vtf.SO3.from_matrix(rot).wxyz


class _PlotBuffer:
    """Wrench samples decimated in robot time; cleared when t goes backwards (a new run)."""

    def __init__(self, sample_hz: float, window_s: float) -> None:
        self.dt = 1.0 / sample_hz
        self.rows: deque[np.ndarray] = deque(maxlen=max(2, int(window_s * sample_hz)))
        self.version = 0
        self._last_t = -math.inf

    def add(self, t: float, wrench: Any) -> None:
        if t < self._last_t - 1e-9:
            self.rows.clear()
            self._last_t = -math.inf
        if t - self._last_t < self.dt:
            return
        self._last_t = t
        self.rows.append(np.array([t, *wrench], dtype=float))
        self.version += 1

    def columns(self) -> np.ndarray:
        return np.array(self.rows).T if self.rows else np.zeros((7, 0))


class ViewHandle:
    """The running view. ``update_times`` holds the wall time of each scene update."""

    def __init__(
        self,
        server: viser.ViserServer,
        subscribe: Callable[[Callable[[Telemetry], None]], Any],
        commands: Commands,
        config: ControllerConfig,
        urdf_path: Path,
        view: ViewConfig,
    ) -> None:
        self.server = server
        self.port = server.get_port()
        self.commands = commands
        self.cfg = view
        self.update_count = 0
        self.update_times: deque[float] = deque(maxlen=4096)
        self.messages_received = 0
        self._lock = threading.Lock()
        self._latest: Telemetry | None = None
        self._latest_wall = 0.0
        self._seen = 0
        self._plot = _PlotBuffer(view.plot_sample_hz, view.plot_window_s)
        self._plot_sent = -1
        self._stop = threading.Event()

        self._build_scene(config, urdf_path)
        self._build_gui()
        self._path_reset()
        self._prev_state: str | None = None
        self._next_path = 0.0
        self._next_plot = 0.0
        self._status_text = ""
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

    # ---- scene, sent once -----------------------------------------------------------------
    def _build_scene(self, config: ControllerConfig, urdf_path: Path) -> None:
        s, v = self.server.scene, self.cfg
        s.add_grid("/grid", width=2.0, height=2.0, cell_size=0.1, section_size=0.5)
        s.add_frame("/robot", show_axes=False)
        self.urdf = ViserUrdf(
            self.server, urdf_path, root_node_name="/robot", mesh_color_override=(200, 120, 40)
        )
        names = list(self.urdf.get_actuated_joint_names())
        file_order = _urdf_joint_order(urdf_path)
        self._q_index = np.array([file_order.index(n) for n in names])  # telemetry -> yourdfpy

        task = config.task
        oMhole = hole_frame(task.hole_position_base, task.hole_normal_base)
        self.oMhole = oMhole
        hole_q, hole_p = _wxyz(oMhole.rotation), oMhole.translation
        s.add_frame("/hole", show_axes=False, wxyz=hole_q, position=hole_p)
        s.add_box(
            "/hole/plate",
            color=(150, 150, 160),
            dimensions=(v.plate_size_m, v.plate_size_m, v.plate_thickness_m),
            position=(0.0, 0.0, -v.plate_thickness_m / 2),  # surface at the hole plane
        )
        r = v.hole_radius_m
        ring = _ring(0.6 * r, r, 1e-3)
        s.add_mesh_simple(
            "/hole/nominal",
            ring.vertices,
            ring.faces,
            color=NOMINAL_RGB,
            position=(0.0, 0.0, 0.5e-3),
        )

        # task frame: z into the hole. Before contact, a guess: the hole frame turned by pi
        # about x (tool z = -hole z); the telemetry's task_origin/task_wxyz replaces it.
        flip = np.diag([1.0, -1.0, -1.0])
        self._task_default = (_wxyz(oMhole.rotation @ flip), hole_p.copy())
        self.task = s.add_frame(
            "/task", show_axes=False, wxyz=self._task_default[0], position=self._task_default[1]
        )
        self._pitch_drawn = -1.0
        self.planned = None
        self._draw_planned(config.search.pitch_m, config.search)
        self.target = s.add_icosphere("/task/target", radius=1.2e-3, color=PLANNED_RGB)
        located = _ring(0.6 * r, r, 1e-3)
        self.located = s.add_mesh_simple(
            "/task/located",
            located.vertices,
            located.faces,
            color=LOCATED_RGB,
            position=(0.0, 0.0, -1.0e-3),
            visible=False,
        )  # task z points into the plate: -1 mm is just in front of its surface

        self.tcp = s.add_frame("/tcp", axes_length=0.03, axes_radius=0.0015)
        arrow = dict(shaft_radius=0.0025, head_radius=0.006, head_length=0.012)
        zero = np.zeros((1, 2, 3))
        self.force_arrow = s.add_arrows("/tcp/force", zero, colors=FORCE_RGB, **arrow)
        self.torque_arrow = s.add_arrows("/tcp/torque", zero, colors=TORQUE_RGB, **arrow)

        cam = self.server.initial_camera
        cam.position, cam.look_at, cam.up = (1.05, -0.85, 0.75), (0.4, 0.0, 0.3), (0, 0, 1)

    def _draw_planned(self, pitch: float, search) -> None:
        """The planned spiral (same curve for both spiral timings) as line segments, once."""
        spiral = ConstantSpeedSpiral(pitch, search.path_speed_mps, max_radius=search.max_radius_m)
        turns = search.max_radius_m / pitch
        xy = planned_path(spiral, search.max_radius_m, int(min(2000, 60 * turns + 2)))
        pts = np.column_stack([xy, np.zeros(len(xy))])
        segs = np.stack([pts[:-1], pts[1:]], axis=1)
        if self.planned is not None:
            self.planned.remove()
        self.planned = self.server.scene.add_line_segments(
            "/task/planned", segs, colors=PLANNED_RGB, thickness=0.4e-3
        )
        self._pitch_drawn = pitch
        self._search = search

    # ---- GUI --------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.configure_theme(show_share_button=False, control_width="medium", titlebar_content=None)
        self.buttons: dict[str, viser.GuiButtonHandle] = {}
        self.buttons["stop"] = gui.add_button(
            "STOP", color="red", icon=viser.Icon.HAND_STOP, hint="Stop the robot now"
        )
        self.status_md = gui.add_markdown("**state** -")
        with gui.add_folder("Run"):
            self.buttons["start"] = gui.add_button(
                "Start", color="green", icon=viser.Icon.PLAYER_PLAY
            )
            self.buttons["calibrate"] = gui.add_button("Calibrate", icon=viser.Icon.SCALE)
            self.buttons["reset"] = gui.add_button("Reset", icon=viser.Icon.REFRESH)
            self.command_md = gui.add_markdown("")
        for name, button in self.buttons.items():
            button.on_click(self._make_click(name))
        with gui.add_folder("Wrench (tool frame, applied by the tool)"):
            self.force_plot = self._add_plot("Force [N]", ("fx", "fy", "fz"))
            self.torque_plot = self._add_plot("Torque [N*m]", ("tx", "ty", "tz"))
        with gui.add_folder("Arrows", expand_by_default=False):
            gui.add_markdown("force red, torque blue, at the bolt tip")
            self.force_scale = gui.add_number(
                "force [mm/N]", float(self.cfg.force_scale_mm_per_N), min=0.0, max=100.0, step=0.5
            )
            self.torque_scale = gui.add_number(
                "torque [mm/(N*m)]",
                float(self.cfg.torque_scale_mm_per_Nm),
                min=0.0,
                max=2000.0,
                step=10.0,
            )

    def _add_plot(self, title: str, labels: tuple[str, str, str]) -> viser.GuiUplotHandle:
        series = [viser.uplot.Series(label="t [s]")] + [
            viser.uplot.Series(label=lab, stroke=col, width=1.5)
            for lab, col in zip(labels, AXIS_STROKES, strict=True)
        ]
        empty = tuple(np.zeros(1) for _ in range(4))
        return self.server.gui.add_uplot(
            data=empty,
            series=tuple(series),
            title=title,
            aspect=2.0,
            scales={"x": viser.uplot.Scale(time=False, auto=True)},
        )

    def _make_click(self, name: str) -> Callable[[viser.GuiEvent], None]:
        def on_click(event: viser.GuiEvent) -> None:
            try:
                ok, message = getattr(self.commands, name)()
            except Exception as exc:  # a command must never kill the GUI thread
                ok, message = False, f"{type(exc).__name__}: {exc}"
            text = f"{name}: {'ok' if ok else 'refused'}" + (f" ({message})" if message else "")
            self.command_md.content = text
            if event.client is not None:
                event.client.add_notification(
                    name.capitalize(),
                    message or ("ok" if ok else "refused"),
                    color="green" if ok else "red",
                    auto_close_seconds=4.0,
                )
            if name == "stop":
                self.server.flush()

        return on_click

    # ---- the viz thread -------------------------------------------------------------------------
    def _run(self) -> None:
        period = 1.0 / self.cfg.rate_hz
        next_tick = time.monotonic()
        while not self._stop.is_set():
            next_tick += period
            try:
                self._tick(time.monotonic())
            except Exception as exc:  # keep the view alive; show what went wrong
                self._set_status(f"**view error** `{type(exc).__name__}: {exc}`")
            delay = next_tick - time.monotonic()
            if delay < 0:
                next_tick = time.monotonic()
            elif self._stop.wait(delay):
                break

    def _tick(self, now: float) -> None:
        with self._lock:
            msg, wall, n = self._latest, self._latest_wall, self.messages_received
            plot = self._plot.columns() if self._plot.version != self._plot_sent else None
            plot_version = self._plot.version
        if msg is None or n == self._seen:
            if msg is None or now - wall > self.cfg.stale_s:
                self._set_status("**no telemetry**")
            return
        self._seen = n
        with self.server.atomic():
            self._update_robot(msg)
            self._update_task(msg)
            self._update_path(msg, now)
            self._set_status(self._status(msg))
            if plot is not None and now >= self._next_plot:
                self._next_plot = now + 1.0 / self.cfg.plot_rate_hz
                self._plot_sent = plot_version
                self.force_plot.data = (plot[0], plot[1], plot[2], plot[3])
                self.torque_plot.data = (plot[0], plot[4], plot[5], plot[6])
        self.update_count += 1
        self.update_times.append(now)

    def _update_robot(self, msg: Telemetry) -> None:
        q = msg.get("q")
        if q is not None:
            self.urdf.update_cfg(np.asarray(q, dtype=float)[self._q_index])
        p, wxyz = msg.get("tool_position"), msg.get("tool_wxyz")
        if p is not None and wxyz is not None:
            self.tcp.position, self.tcp.wxyz = np.asarray(p), np.asarray(wxyz)
        w = msg.get("wrench")
        if w is None:
            return
        w = np.asarray(w, dtype=float)
        for arrow, vec, scale in (
            (self.force_arrow, w[:3], self.force_scale.value * 1e-3),
            (self.torque_arrow, w[3:], self.torque_scale.value * 1e-3),
        ):
            end = vec * scale
            shown = bool(np.linalg.norm(end) > 2e-3)  # shorter: a lone arrow head, hide it
            if shown:
                arrow.points = np.array([[[0.0, 0.0, 0.0], end]])
            arrow.visible = shown

    def _update_task(self, msg: Telemetry) -> None:
        origin, wxyz = msg.get("task_origin"), msg.get("task_wxyz")
        if origin is not None and wxyz is not None:
            self.task.position, self.task.wxyz = np.asarray(origin), np.asarray(wxyz)
        else:
            self.task.wxyz, self.task.position = self._task_default
        spiral = msg.get("spiral") or {}
        pitch = spiral.get("planned_pitch")
        if pitch and abs(pitch - self._pitch_drawn) > 1e-9 and pitch > 0:
            self._draw_planned(float(pitch), self._search)
        if spiral.get("x") is not None and spiral.get("y") is not None:
            self.target.position = (float(spiral["x"]), float(spiral["y"]), 0.0)
        located = msg.get("located_hole")
        if located is not None:
            self.located.position = (float(located[0]), float(located[1]), -1.0e-3)
        self.located.visible = located is not None

    # ---- travelled path: chunk nodes, only the last one is resent ------------------------------
    def _path_reset(self) -> None:
        for node in getattr(self, "_chunks", []):
            node.remove()
        self._chunks: list[Any] = []
        self._chunk_k = 0
        self._current_node: Any = None
        self._current: list[np.ndarray] = []  # segments of the last chunk
        self._last_point: np.ndarray | None = None
        self._path_dirty = False

    def _update_path(self, msg: Telemetry, now: float) -> None:
        state = msg.get("state")
        if state != self._prev_state and state in ("running", "calibrating"):
            self._path_reset()  # a new run
        self._prev_state = state
        p = msg.get("tool_position")
        if p is None:
            return
        p = np.asarray(p, dtype=float)
        if self._last_point is None:
            self._last_point = p
        elif np.linalg.norm(p - self._last_point) >= self.cfg.path_spacing_m:
            self._current.append(np.stack([self._last_point, p]))
            self._last_point = p
            self._path_dirty = True
        if self._path_dirty and now >= self._next_path:
            self._next_path = now + 1.0 / self.cfg.path_rate_hz
            self._flush_path()

    def _flush_path(self) -> None:
        segs = np.array(self._current)
        if self._current_node is None:
            self._current_node = self.server.scene.add_line_segments(
                f"/path/actual/{self._chunk_k}", segs, colors=TRAVELLED_RGB, thickness=0.5e-3
            )
            self._chunks.append(self._current_node)
        else:
            self._current_node.points = segs
        self._path_dirty = False
        if len(self._current) >= self.cfg.path_chunk:  # full: the next point opens a new node
            self._chunk_k += 1
            self._current, self._current_node = [], None
            while len(self._chunks) * self.cfg.path_chunk > self.cfg.path_max_segments:
                self._chunks.pop(0).remove()

    # ---- status ------------------------------------------------------------------------
    @staticmethod
    def _status(msg: Telemetry) -> str:
        loop = msg.get("loop") or {}
        lines = [
            f"**state** `{msg.get('state', '-')}` &nbsp; **phase** `{msg.get('phase', '-')}`",
            f"**result** `{msg.get('result') or '-'}`",
        ]
        turns, axial = msg.get("turns"), msg.get("axial")
        if turns is not None and axial is not None:
            lines.append(f"turns {float(turns):.2f} &nbsp; axial {float(axial) * 1e3:.2f} mm")
        if loop.get("rate_hz") is not None:
            overrun = float(loop.get("overrun_fraction") or 0.0)
            lines.append(f"loop {float(loop['rate_hz']):.0f} Hz, overrun {overrun:.1%}")
        return "  \n".join(lines)

    def _set_status(self, text: str) -> None:
        if text != self._status_text:
            self._status_text = text
            self.status_md.content = text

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
) -> ViewHandle:
    """Start the viser server on host:port (0: ephemeral) and the viz thread.

    subscribe(callback) registers ``callback(telemetry_dict)``; if it returns a callable, that
    is called on stop() to unregister. commands: start/stop/calibrate/reset -> (ok, message).
    Raises RuntimeError if the port is taken (viser would silently move to the next one).
    """
    if subscribe is None or commands is None:
        raise TypeError("start_view needs subscribe and commands")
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
        return ViewHandle(server, subscribe, commands, config, Path(urdf_path), view)
    except Exception:
        server.stop()
        raise
