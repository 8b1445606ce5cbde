"""Camera presets of the 3D view: an overview of the cell and a close-up that follows the bolt tip.

Pure geometry (``Preset``, ``overview``, ``close_up``, ``auto_preset``) plus ``ClientCamera``,
the per-browser state that the viz thread applies to one viser client's camera.

Close-up: the camera looks at the bolt tip from ``CLOSE_UP_DISTANCE_M`` = 0.12 m, tilted
``CLOSE_UP_TILT_DEG`` = 40 deg off the hole normal towards the world's up (so the tool does not hide
the tip), with a vertical field of view of ``CLOSE_UP_FOV_DEG`` = 30 deg. The view then spans
2 * 0.12 m * tan(15 deg) = 64 mm vertically at the tip: the hole ring (7 mm outer radius, 14 mm
across) fills 22 % of the view's height (17 % along the tilt, foreshortened by cos 40 deg), the
spiral of the default search (up to 8 mm radius, 1 mm pitch) 25 %, one millimetre is 11 px of a
720 px high view (a spiral turn is 11 px apart), and a 5 N contact force at the default 5 mm/N is
a 25 mm arrow (40 % of the height). In the overview (the whole 2 m cell, as before) the same ring
is about 1.5 % of the height (7 px of a 480 px iframe).

The close-up is chosen automatically from contact until retract starts (``CLOSE_UP_PHASES``);
a preset picked by hand holds until the next run starts, or until "auto" is picked.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

CLOSE_UP_DISTANCE_M = 0.12
CLOSE_UP_FOV_DEG = 30.0
CLOSE_UP_TILT_DEG = 40.0
OVERVIEW_FOV_DEG = 50.0
FOLLOW_STEP_M = 0.2e-3  # the close-up camera moves with the tip once it has moved this much
CLOSE_UP_PHASES = frozenset(
    (
        "contact",
        "search",
        "hole_found",
        "screw_in",
        "end_of_screwing",
        "screw_out",
        "backspin",
        "regrip",
        "release",
    )
)
PRESETS = ("auto", "overview", "close_up")


@dataclasses.dataclass(frozen=True)
class Preset:
    name: str
    position: np.ndarray
    look_at: np.ndarray
    up: np.ndarray
    fov_rad: float


def overview(position, look_at) -> Preset:
    return Preset(
        "overview",
        np.asarray(position, dtype=float),
        np.asarray(look_at, dtype=float),
        np.array([0.0, 0.0, 1.0]),
        math.radians(OVERVIEW_FOV_DEG),
    )


def close_up(tip, normal) -> Preset:
    """Looking at the tip from the plate's side of the hole, tilted towards world up.

    tip (3,): bolt tip in the base frame [m]; normal (3,): the hole normal, out of the plate."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    up = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    side = up - n * float(up @ n)
    side /= np.linalg.norm(side)
    tilt = math.radians(CLOSE_UP_TILT_DEG)
    offset = CLOSE_UP_DISTANCE_M * (math.cos(tilt) * n + math.sin(tilt) * side)
    tip = np.asarray(tip, dtype=float)
    return Preset("close_up", tip + offset, tip.copy(), up, math.radians(CLOSE_UP_FOV_DEG))


def auto_preset(phase: str | None) -> str:
    return "close_up" if phase in CLOSE_UP_PHASES else "overview"


class ClientCamera:
    """What one browser's camera should show; ``step`` says what to change this tick."""

    def __init__(self) -> None:
        self.mode = "auto"  # or a preset picked by hand
        self.shown: str | None = None  # the preset last applied
        self.tip: np.ndarray | None = None  # the tip the close-up was last placed at
        self._state: str | None = None

    def pick(self, mode: str) -> None:
        if mode not in PRESETS:
            raise ValueError(f"camera preset {mode!r}: must be one of {', '.join(PRESETS)}")
        self.mode = mode
        self.shown = None  # apply it on the next tick, even if it is the same

    def wanted(self, state: str | None, phase: str | None) -> str:
        if state != self._state and state in ("running", "calibrating") and self.mode != "auto":
            self.mode = "auto"  # a new run: back to automatic
        self._state = state
        return auto_preset(phase) if self.mode == "auto" else self.mode
