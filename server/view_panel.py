"""The GUI panel of the operator view: command buttons, status text, wrench plots, arrow scales.

Buttons run in viser's thread pool and call ``commands`` (the same guarded functions the REST
API uses); a command that raises is reported as refused, never kills the GUI thread. The plots
read a ring buffer of wrench samples decimated in robot time (``PlotBuffer``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from server.auth import Role

if TYPE_CHECKING:
    from server.viser_view import Commands, Telemetry, ViewConfig

AXIS_STROKES = ("#d62728", "#2ca02c", "#1f77b4")  # x, y, z
CAMERA_LABELS = ("Auto", "Overview", "Close-up")
CAMERA_PRESETS = ("auto", "overview", "close_up")


class PlotBuffer:
    """Wrench samples decimated in robot time; cleared when t goes backwards (a new run)."""

    def __init__(self, sample_hz: float, window_s: float) -> None:
        self.dt = 1.0 / sample_hz
        self.rows: deque[np.ndarray] = deque(maxlen=max(2, int(window_s * sample_hz)))
        self.version = 0
        self._last_t = -math.inf

    def clear(self) -> None:
        self.rows.clear()
        self._last_t = -math.inf
        self.version += 1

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


def status_markdown(msg: Telemetry) -> str:
    """The status text for one telemetry message: state, phase, result, turns, loop rate."""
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


class Panel:
    """The GUI handles of one standalone client (``gui`` is its ``client.gui``); built on connect.

    Stop is there for every role; Start, Calibrate and Reset only from the operator role up (and
    the click checks the role again). ``commands`` None (a replay, pipebolt/replay/view.py):
    no command buttons at all. The camera buttons call ``on_camera(preset)``; the arrow
    scales are shared by all clients (the scene is), ``scales`` holds them.
    """

    def __init__(
        self,
        gui: Any,
        server: viser.ViserServer,
        commands: Commands | None,
        view: ViewConfig,
        *,
        role: Role = Role.ENGINEER,
        on_camera: Callable[[str], None] | None = None,
        scales: list[float] | None = None,
    ) -> None:
        self.server = server
        self.gui = gui
        self.commands = commands
        self.role = role
        self.status_text = ""
        self.scales = (
            scales
            if scales is not None
            else [float(view.force_scale_mm_per_N), float(view.torque_scale_mm_per_Nm)]
        )
        gui.configure_theme(show_share_button=False, control_width="medium", titlebar_content=None)
        self.buttons: dict[str, viser.GuiButtonHandle] = {}
        if commands is None:
            self.status_md = gui.add_markdown("**state** -")
        else:
            self._add_commands(gui, role)
        with gui.add_folder("Camera"):
            self.camera_buttons = gui.add_button_group("view", CAMERA_LABELS)
            self.camera_md = gui.add_markdown("camera `auto`")
        self.camera_buttons.on_click(self._camera_click)
        self.on_camera = on_camera
        with gui.add_folder("Wrench (tool frame, applied by the tool)"):
            self.force_plot = self._add_plot("Force [N]", ("fx", "fy", "fz"))
            self.torque_plot = self._add_plot("Torque [N*m]", ("tx", "ty", "tz"))
        with gui.add_folder("Arrows", expand_by_default=False):
            gui.add_markdown("force red, torque blue, at the bolt tip")
            self.force_scale = gui.add_number(
                "force [mm/N]", self.scales[0], min=0.0, max=100.0, step=0.5
            )
            self.torque_scale = gui.add_number(
                "torque [mm/(N*m)]", self.scales[1], min=0.0, max=2000.0, step=10.0
            )
        self.force_scale.on_update(lambda _: self._set_scale(0, self.force_scale.value))
        self.torque_scale.on_update(lambda _: self._set_scale(1, self.torque_scale.value))

    def _add_commands(self, gui: Any, role: Role) -> None:
        self.buttons["stop"] = gui.add_button(
            "STOP", color="red", icon=viser.Icon.HAND_STOP, hint="Stop the robot now"
        )
        self.status_md = gui.add_markdown("**state** -")
        with gui.add_folder("Run"):
            if role >= Role.OPERATOR:
                self.buttons["start"] = gui.add_button(
                    "Start", color="green", icon=viser.Icon.PLAYER_PLAY
                )
                self.buttons["calibrate"] = gui.add_button("Calibrate", icon=viser.Icon.SCALE)
                self.buttons["reset"] = gui.add_button("Reset", icon=viser.Icon.REFRESH)
            else:
                gui.add_markdown(f"role `{role.name.lower()}`: Stop only")
            self.command_md = gui.add_markdown("")
        for name, button in self.buttons.items():
            button.on_click(self._make_click(name))

    def _set_scale(self, i: int, value: float) -> None:
        self.scales[i] = float(value)

    def _camera_click(self, event: viser.GuiEvent) -> None:
        preset = CAMERA_PRESETS[CAMERA_LABELS.index(self.camera_buttons.value)]
        if self.on_camera is not None:
            self.on_camera(preset)

    def show_camera(self, mode: str, shown: str | None) -> None:
        text = f"camera `{mode}`" + (f" (showing `{shown}`)" if mode == "auto" and shown else "")
        if self.camera_md.content != text:
            self.camera_md.content = text

    def _add_plot(self, title: str, labels: tuple[str, str, str]) -> viser.GuiUplotHandle:
        series = [viser.uplot.Series(label="t [s]")] + [
            viser.uplot.Series(label=lab, stroke=col, width=1.5)
            for lab, col in zip(labels, AXIS_STROKES, strict=True)
        ]
        empty = tuple(np.zeros(1) for _ in range(4))
        return self.gui.add_uplot(
            data=empty,
            series=tuple(series),
            title=title,
            aspect=2.0,
            scales={"x": viser.uplot.Scale(time=False, auto=True)},
        )

    def _make_click(self, name: str) -> Callable[[viser.GuiEvent], None]:
        def on_click(event: viser.GuiEvent) -> None:
            try:
                if name != "stop" and self.role < Role.OPERATOR:
                    raise PermissionError(f"role {self.role.name.lower()} may only stop")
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

    def set_plots(self, columns: np.ndarray) -> None:
        """columns: rows t, fx, fy, fz, tx, ty, tz (PlotBuffer.columns)."""
        c = columns
        self.force_plot.data = (c[0], c[1], c[2], c[3])
        self.torque_plot.data = (c[0], c[4], c[5], c[6])

    def set_status(self, text: str) -> None:
        """Resend the status markdown only when it changed."""
        if text != self.status_text:
            self.status_text = text
            self.status_md.content = text
