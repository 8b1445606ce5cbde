"""What the state machine tells the admittance loop each cycle: a reference pose, a mode per
axis, a desired wrench, inertia scales and whether to tare.

Axis modes (control = tool frame):
- POSITION: not selected, the arm follows the reference stiffly;
- SPRING:   admittance with the configured stiffness (compliant about the reference);
- FORCE:    admittance with zero stiffness: the axis moves until the measured wrench equals the
            desired one (force / torque control, the paper's "virtual force").
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin


class AxisMode(enum.Enum):
    POSITION = 0
    SPRING = 1
    FORCE = 2


POSITION, SPRING, FORCE = AxisMode.POSITION, AxisMode.SPRING, AxisMode.FORCE
Modes = tuple[AxisMode, ...]

ALL_POSITION: Modes = (POSITION,) * 6
SEEK: Modes = (SPRING, SPRING, FORCE, SPRING, SPRING, SPRING)  # contact and search
CENTRE: Modes = (FORCE, FORCE, FORCE, SPRING, SPRING, SPRING)  # the chamfer centres the bolt
SCREW: Modes = (FORCE,) * 6
RETRACT: Modes = (FORCE, FORCE, POSITION, FORCE, FORCE, SPRING)

UNIT_SCALE = (1.0,) * 6


@dataclass
class PhaseOutput:
    oMref: pin.SE3
    modes: Modes = ALL_POSITION
    wrench_desired: np.ndarray = field(default_factory=lambda: np.zeros(6))
    # mass and damping multipliers per axis (same factor on both: the discrete stability,
    # which depends on dt*B/M and dt^2*K/M, is unchanged when K = 0)
    inertia_scale: tuple[float, ...] = UNIT_SCALE
    # holding still in free space: the cycle averages the readings to re-estimate the bias
    tare: bool = False


def z_scale(s: float) -> tuple[float, ...]:
    """Inertia scale that multiplies only the z mass and damping."""
    return (1.0, 1.0, s, 1.0, 1.0, 1.0)


def push(fz: float) -> np.ndarray:
    """The desired wrench of a pure push along tool z [N]."""
    w = np.zeros(6)
    w[2] = fz
    return w
