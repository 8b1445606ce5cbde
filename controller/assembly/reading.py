"""One cycle's inputs, as a phase's update sees them. The machine keeps one and refills it every
cycle (no allocation on the hot path): a phase must not keep a reference to it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin


@dataclass(slots=True)
class Reading:
    t: float = 0.0  # the phase clock: robot time minus the time spent paused [s]
    elapsed: float = 0.0  # since the phase began [s]
    oMtool: pin.SE3 = field(default_factory=pin.SE3.Identity)  # measured tool pose
    oMcmd: pin.SE3 = field(default_factory=pin.SE3.Identity)  # last cycle's commanded pose
    # compensated, filtered, tool frame, applied convention [N, N*m]; plain floats: the phases
    # index single components, cheaper than numpy scalars
    wrench: list[float] = field(default_factory=lambda: [0.0] * 6)
    q: np.ndarray = field(default_factory=lambda: np.zeros(6))  # measured joints [rad]
    wrench_raw: np.ndarray = field(default_factory=lambda: np.zeros(6))  # before the filter
    gripper_closed: bool = True  # the backend's gripper holds the bolt
    gripper_force_N: float = float("nan")  # its holding force; NaN: not measured
