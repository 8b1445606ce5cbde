"""Task geometry: where the hole is, as a frame (docs/conventions.md, frame `hole`)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike


def hole_frame(position_base: ArrayLike, normal_base: ArrayLike) -> pin.SE3:
    """oMhole with z = the plate normal (out of the plate); x chosen horizontal when possible.

    position_base (3,): hole centre on the plate surface [m]; normal_base (3,): any length."""
    z = np.asarray(normal_base, dtype=float)
    z = z / np.linalg.norm(z)
    ref = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return pin.SE3(np.column_stack([x, y, z]), np.asarray(position_base, dtype=float))
