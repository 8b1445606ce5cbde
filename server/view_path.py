"""The travelled tool path in the operator view, chunked so that only the last chunk is resent.

A new point is added after ``path_spacing_m`` of tip travel; the last chunk's node is resent
at most ``path_rate_hz``; a full chunk (``path_chunk`` segments) is frozen and the next point
opens a new node; chunks beyond ``path_max_segments`` are dropped, oldest first.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from server.view_scene import TRAVELLED_RGB

if TYPE_CHECKING:
    from server.viser_view import Telemetry, ViewConfig


class TravelledPath:
    def __init__(self, server: viser.ViserServer, view: ViewConfig) -> None:
        self.server = server
        self.cfg = view
        self.chunks: list[Any] = []
        self.reset()
        self._prev_state: str | None = None
        self._next_path = 0.0

    def reset(self) -> None:
        """Drop every chunk node (a new run)."""
        for node in self.chunks:
            node.remove()
        self.chunks = []
        self._chunk_k = 0
        self._current_node: Any = None
        self._current: list[np.ndarray] = []  # segments of the last chunk
        self._last_point: np.ndarray | None = None
        self._path_dirty = False

    def update(self, msg: Telemetry, now: float) -> None:
        state = msg.get("state")
        if state != self._prev_state and state in ("running", "calibrating"):
            self.reset()  # a new run
        self._prev_state = state
        p = msg.get("tool_position")
        if p is None:
            return
        self._add(np.asarray(p, dtype=float))
        if self._path_dirty and now >= self._next_path:
            self._next_path = now + 1.0 / self.cfg.path_rate_hz
            self._flush()

    def rebuild(self, points: np.ndarray) -> None:
        """The path of tip positions ``points`` (n, 3) [m] in base, at once (a replay's seek)."""
        self.reset()
        for p in np.asarray(points, dtype=float):
            self._add(p)
            if len(self._current) >= self.cfg.path_chunk:
                self._flush()
        if self._path_dirty:
            self._flush()

    def _add(self, p: np.ndarray) -> None:
        if self._last_point is None:
            self._last_point = p
        elif np.linalg.norm(p - self._last_point) >= self.cfg.path_spacing_m:
            self._current.append(np.stack([self._last_point, p]))
            self._last_point = p
            self._path_dirty = True

    def _flush(self) -> None:
        segs = np.array(self._current)
        if self._current_node is None:
            self._current_node = self.server.scene.add_line_segments(
                f"/path/actual/{self._chunk_k}", segs, colors=TRAVELLED_RGB, thickness=0.5e-3
            )
            self.chunks.append(self._current_node)
        else:
            self._current_node.points = segs
        self._path_dirty = False
        if len(self._current) >= self.cfg.path_chunk:  # full: the next point opens a new node
            self._chunk_k += 1
            self._current, self._current_node = [], None
            while len(self.chunks) * self.cfg.path_chunk > self.cfg.path_max_segments:
                self.chunks.pop(0).remove()
