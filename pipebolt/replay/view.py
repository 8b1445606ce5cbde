"""The replay in the browser: the live view's own scene, path, plots and camera
(server/viser_view.py ViewHandle) fed from a Track instead of a controller, plus the replay
panel (play / pause, speed, time slider, readout).

No controller behind it: the per-client panel has no command buttons (Panel with commands
None). One thread: the view's viz thread calls ``ReplayView._before_tick`` at the top of
every tick, which feeds the frame of the playhead's time (pipebolt/replay/player.py) to the
view, so every tick while playing is a scene update; after a seek (or a loop) it first rebuilds
the travelled path and the plot history up to that time. The replay panel is on the server's
GUI (``server.gui``): every browser shares one playhead and sees the same controls.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import viser

from controller.config import ControllerConfig
from server.viser_view import LOOPBACK, Telemetry, ViewConfig, ViewHandle

from .player import SPEEDS, Frames, Playhead
from .track import Track, phase_spans

RATE_HZ = 60.0  # the replay's scene update cap [Hz] (the target: 30 Hz or more at 1x)
READOUT_HZ = 5.0  # slider and readout refresh while playing [Hz]


def speed_label(speed: float) -> str:
    return f"{speed:g}x"


class ReplayPanel:
    """The replay controls on a viser GUI (the server's: shared by every browser)."""

    def __init__(self, gui: Any, playhead: Playhead, track: Track) -> None:
        self.playhead = playhead
        self.track = track
        speeds = sorted({*SPEEDS, playhead.speed})
        with gui.add_folder("Replay"):
            self.info_md = gui.add_markdown(_run_line(track))
            self.play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self.speed = gui.add_dropdown(
                "speed", [speed_label(s) for s in speeds], initial_value=speed_label(playhead.speed)
            )
            step = max(0.01, round((track.t1 - track.t0) / 2000, 2))
            self.slider = gui.add_slider(
                "time [s]", min=track.t0, max=track.t1, step=step, initial_value=playhead.time()
            )
            self.readout = gui.add_markdown("")
        self.play.on_click(lambda _: self.playhead.toggle())
        self.speed.on_update(self._on_speed)
        self.slider.on_update(self._on_slider)
        self._text = ""
        self._playing = False

    def _on_speed(self, event: viser.GuiEvent) -> None:
        if event.client is not None:
            self.playhead.set_speed(float(self.speed.value.rstrip("x")))

    def _on_slider(self, event: viser.GuiEvent) -> None:
        if event.client is not None:  # a browser moved it (not show() below)
            self.playhead.seek(float(self.slider.value))

    def show(self, t: float, phase: str, playing: bool) -> None:
        """The readout and the slider at robot time t (viser sends only what changed)."""
        text = (
            f"t **{t:.2f}** s of [{self.track.t0:.2f}, {self.track.t1:.2f}] &nbsp; "
            f"phase `{phase}` &nbsp; {speed_label(self.playhead.speed)}"
            + ("" if playing else " &nbsp; paused")
        )
        if text != self._text:
            self._text = text
            self.readout.content = text
        if playing != self._playing:  # the button only when it changes (a click stays on it)
            self._playing = playing
            self.play.label = "Pause" if playing else "Play"
            self.play.icon = viser.Icon.PLAYER_PAUSE if playing else viser.Icon.PLAYER_PLAY
        self.slider.value = min(max(round(t, 2), self.track.t0), self.track.t1)


def _run_line(track: Track) -> str:
    info = track.info
    name = f"run {info.run_id}" if info.run_id is not None else Path(info.source).name
    result = info.result or "-"
    phases = " ".join(p for p, _, _ in phase_spans(track) if p)
    line = f"**{name}** &nbsp; result `{result}`" + (f" ({info.state})" if info.state else "")
    if info.reason:
        line += f"  \n{info.reason}"
    return line + f"  \n{len(track)} rows, {track.t1 - track.t0:.1f} s: {phases}"


class ReplayView:
    """A replay of `track` on viser at host:port (0: a free port), at the playhead's time:
    it moves once ``playhead.play()`` is called (the command does, unless --paused)."""

    def __init__(
        self,
        track: Track,
        frames: Frames,
        playhead: Playhead,
        *,
        config: ControllerConfig,
        urdf_path: Path,
        host: str = "127.0.0.1",
        port: int = 8080,
        view: ViewConfig | None = None,
    ) -> None:
        self.track, self.frames, self.playhead = track, frames, playhead
        self.cfg = view or ViewConfig(rate_hz=RATE_HZ, stale_s=math.inf)
        server = viser.ViserServer(host=host, port=port, label="pipebolt replay", verbose=False)
        if port != 0 and server.get_port() != port:
            got = server.get_port()
            server.stop()
            raise RuntimeError(f"viser port {port} on {host} is taken (viser moved to {got})")
        self.host = host
        self.public = host not in LOOPBACK
        self._callbacks: list[Callable[[Telemetry], None]] = []
        self._version = -1
        self._last_t = math.nan
        self._next_readout = 0.0
        self._lock = threading.Lock()
        try:
            self.panel = ReplayPanel(server.gui, playhead, track)
            self.view = ViewHandle(server, self._subscribe, None, config, urdf_path, self.cfg)
        except Exception:
            server.stop()
            raise
        self.view.before_tick = self._before_tick
        self.port = self.view.port

    def _subscribe(self, callback: Callable[[Telemetry], None]) -> Callable[[], None]:
        with self._lock:
            self._callbacks.append(callback)
        return lambda: self._callbacks.remove(callback)

    # ---- on the view's viz thread ------------------------------------------------------
    def _before_tick(self, now: float) -> None:
        t, playing, version = self.playhead.state()
        jumped = version != self._version
        if jumped:
            self._version = version
            self._rebuild(t)
        if jumped or t != self._last_t:
            self._last_t = t
            msg = self.frames.at(t)
            for callback in list(self._callbacks):
                callback(msg)
        if jumped or now >= self._next_readout:
            self._next_readout = now + 1.0 / READOUT_HZ
            self.panel.show(t, str(self.track.phase[self.track.index(t)]), playing)

    def _rebuild(self, t: float) -> None:
        """The travelled path and the plot window up to robot time t (after a jump)."""
        tr = self.track
        n = tr.index(t) + 1
        self.view.path.rebuild(tr.tip[:n])
        lo = tr.index(t - self.cfg.plot_window_s)
        self.view.replace_plot(tr.t[lo:n], tr.wrench[lo:n])

    # ---- lifecycle ---------------------------------------------------------------------
    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def stop(self) -> None:
        """Stop the viz thread and the server; the port is free when this returns."""
        self.view.stop()
