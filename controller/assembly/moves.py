"""The two position moves: the approach to the standoff above the nominal hole (ending with a
still window in free space for the tare), and the retract along -tool z at the end."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from .codes import Abort, Next, Phase, Result, Step
from .output import RETRACT
from .reading import Reading

if TYPE_CHECKING:
    from .machine import AssemblyStateMachine


def _smoothstep(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u * u * (3 - 2 * u)


# ---- approach: position move to the standoff above the nominal hole --------------------------
@dataclass(slots=True)
class ApproachState:
    start: pin.SE3  # the commanded pose when the approach began
    goal: pin.SE3  # the standoff pose, tool z into the plate
    dlog: np.ndarray  # rotation start -> goal, in start axes (log3) [rad]
    duration: float  # of the move [s]


def enter_approach(sm: AssemblyStateMachine, t: float, oMcmd: pin.SE3) -> ApproachState:
    n = sm.oMhole.rotation[:, 2]
    z_tool = -n
    x0 = oMcmd.rotation[:, 0]
    x_tool = x0 - (x0 @ z_tool) * z_tool
    if np.linalg.norm(x_tool) < 1e-6:
        x_tool = np.cross(oMcmd.rotation[:, 1], z_tool)
    x_tool /= np.linalg.norm(x_tool)
    rot_goal = np.column_stack([x_tool, np.cross(z_tool, x_tool), z_tool])
    p_goal = sm.oMhole.translation + n * sm.cfg.task.standoff_m
    start = oMcmd.copy()
    dlog = pin.log3(start.rotation.T @ rot_goal)
    dist = float(np.linalg.norm(p_goal - oMcmd.translation))
    ang = float(np.linalg.norm(dlog))
    duration = max(0.5, 1.5 * dist / sm.cfg.task.approach_speed_mps, 1.5 * ang / 0.5)
    return ApproachState(start, pin.SE3(rot_goal, p_goal), dlog, duration)


def update_approach(sm: AssemblyStateMachine, st: ApproachState, r: Reading) -> Step:
    u = _smoothstep(r.elapsed / st.duration)
    start = st.start
    sm.out.oMref = pin.SE3(
        start.rotation @ pin.exp3(st.dlog * u),
        start.translation + u * (st.goal.translation - start.translation),
    )
    hold = sm.cfg.task.tare_s
    sm.out.tare = hold > 0.0 and r.elapsed > st.duration + 0.05  # settled at the goal
    w = r.wrench
    if math.hypot(w[0], w[1], w[2]) > 2 * sm.cfg.gains.desired_wrench[2] + 5.0:
        return Abort(Result.FORCE_LIMIT, "unexpected contact during the approach")
    if r.elapsed > st.duration + 0.05 + hold:
        return Next(Phase.CONTACT, st.goal)
    return None


# ---- retract: back away along -tool z, lateral axes free ---------------------------------------
@dataclass(slots=True)
class RetractState:
    start: pin.SE3  # the commanded pose when the retract began
    duration: float  # of the move [s]


def enter_retract(sm: AssemblyStateMachine, t: float, oMcmd: pin.SE3) -> RetractState:
    r = sm.cfg.retract
    sm.out.modes = RETRACT
    sm.out.wrench_desired = np.zeros(6)
    return RetractState(oMcmd.copy(), r.distance_m / r.speed_mps)


def update_retract(sm: AssemblyStateMachine, st: RetractState, r: Reading) -> Step:
    u = min(r.elapsed / st.duration, 1.0)
    start = st.start
    sm.out.oMref = pin.SE3(
        start.rotation,
        start.translation - start.rotation[:, 2] * (sm.cfg.retract.distance_m * u),
    )
    return Next(Phase.DONE) if r.elapsed > st.duration + 0.2 else None
