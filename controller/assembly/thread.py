"""The bolt in the thread: what screw_in, end_of_screwing and screw_out share. A new one is
made when screw_in begins."""

from __future__ import annotations

from dataclasses import dataclass

import pinocchio as pin


@dataclass(slots=True)
class ThreadState:
    turned: float = 0.0  # rotation about tool z since screw_in began [rad]
    peak_turned: float = 0.0  # the largest `turned` so far [rad]
    omega_z: float = 0.0  # rotation rate about tool z in the last cycle [rad/s]
    tool_prev: pin.SE3 | None = None  # last cycle's oMtool (None: the phase just began)
    s_seat: float | None = None  # axial position where screw_in began [m]
    end_reason: str = ""  # why screw_in ended well: "target_turns" or "wrist_limit"

    def turn(self, oMtool: pin.SE3, dt: float) -> bool:
        """Integrate one cycle's rotation (dt [s]); True when `turned` reached a new peak."""
        prev = oMtool if self.tool_prev is None else self.tool_prev
        # rotation since the last cycle, in tool axes: prev.rotation^T @ oMtool.rotation
        self.omega_z = pin.log3(prev.actInv(oMtool).rotation).tolist()[2] / dt
        self.tool_prev = oMtool
        self.turned += self.omega_z * dt
        if self.turned > self.peak_turned:
            self.peak_turned = self.turned
            return True
        return False
