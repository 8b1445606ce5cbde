"""The task frame, frozen at contact: origin at the tip where it touched the plate, axes of the
reference orientation, so its z points into the hole. Axial travel `s` is the tip's z in it.
The search then records where in its x-y plane the hole was found."""

from __future__ import annotations

import pinocchio as pin


class TaskFrame:
    __slots__ = ("_axes", "_origin", "hole_xy", "oMtask")

    def __init__(self, oMtask: pin.SE3):
        self.oMtask = oMtask
        self.hole_xy: tuple[float, float] | None = None  # the located hole [m]
        # plain floats for the per-cycle arithmetic
        self._origin = oMtask.translation.tolist()
        self._axes = oMtask.rotation.T.tolist()  # rows: task x, y, z in base axes

    def along(self, axis: int, oMtool: pin.SE3) -> float:
        """Tip position relative to the task origin, along task axis `axis` [m]."""
        (px, py, pz), (ox, oy, oz) = oMtool.translation.tolist(), self._origin
        ax, ay, az = self._axes[axis]
        return ax * (px - ox) + ay * (py - oy) + az * (pz - oz)
