"""Fasten mode's events in the operator view: where the backspin felt the click (the thread
start) and where each re-grip happened, as small labelled spheres at the tool tip. Taken from
the phase transitions in the telemetry (backspin -> screw_in: the click; entering regrip: a
re-grip); cleared when a new run starts."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import viser

if TYPE_CHECKING:
    from server.viser_view import Telemetry

CLICK_RGB = (40, 170, 60)
REGRIP_RGB = (240, 170, 0)


class EventMarks:
    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self.nodes: list[Any] = []
        self.regrips = 0
        self._phase: str | None = None
        self._state: str | None = None

    def reset(self) -> None:
        for node in self.nodes:
            node.remove()
        self.nodes, self.regrips = [], 0

    def update(self, msg: Telemetry) -> None:
        state, phase, tip = msg.get("state"), msg.get("phase"), msg.get("tool_position")
        if state != self._state and state in ("running", "calibrating"):
            self.reset()  # a new run
        self._state = state
        prev, self._phase = self._phase, phase
        if tip is None or phase == prev:
            return
        if prev == "backspin" and phase == "screw_in":
            self._mark("click", tip, CLICK_RGB, "click")
        elif phase == "regrip":
            self.regrips += 1
            self._mark(f"regrip{self.regrips}", tip, REGRIP_RGB, f"regrip {self.regrips}")

    def _mark(self, name: str, tip, rgb: tuple[int, int, int], text: str) -> None:
        s = self.server.scene
        self.nodes.append(s.add_icosphere(f"/marks/{name}", radius=0.8e-3, color=rgb,
                                          position=tuple(tip)))  # fmt: skip
        self.nodes.append(s.add_label(f"/marks/{name}/label", text, position=tuple(tip)))
