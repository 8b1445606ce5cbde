"""Contact: seek the contact force along tool z at a capped speed, slower in the last
millimetre above the nominal plate (the touch-down's overshoot grows with stiffness * speed),
estimate the contact stiffness on touch-down, and freeze the task frame once the force has
held."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import pinocchio as pin

from .codes import Abort, Next, Phase, Result, Step
from .hold import Hold
from .output import SEEK, push, z_scale
from .reading import Reading

if TYPE_CHECKING:
    from .machine import AssemblyStateMachine


@dataclass(slots=True)
class ContactState:
    start: list[float]  # the commanded tip position when the seek began [m]
    axis: list[float]  # tool z at that moment, towards the plate (base axes)
    first: tuple[float, float] | None = None  # (travel [m], fz [N]): first sample in contact
    slow: bool = False  # inside the slow zone above the nominal plate: touch_speed_mps
    touch: Hold = field(default_factory=Hold)  # the contact force held


def enter_contact(sm: AssemblyStateMachine, t: float, oMcmd: pin.SE3) -> ContactState:
    c = sm.cfg.contact
    fz_goal = sm.cfg.gains.desired_wrench[2]
    sm.out.modes = SEEK
    sm.out.wrench_desired = push(fz_goal)
    sm.out.inertia_scale = z_scale(_seek_scale(sm, c.seek_speed_mps))
    return ContactState(oMcmd.translation.tolist(), oMcmd.rotation[:, 2].tolist())


def _seek_scale(sm: AssemblyStateMachine, speed_mps: float) -> float:
    """Guarded seek: z mass and damping scale giving the free-space speed fz_goal / B_z =
    speed_mps (>= 1: never faster than the base gains; capped)."""
    seek = sm.cfg.gains.desired_wrench[2] / (speed_mps * sm.cfg.gains.damping[2])
    return min(max(seek, 1.0), sm.cfg.contact.max_stiffness_scale)


def stiff_scale(sm: AssemblyStateMachine, s: float) -> tuple[float, ...]:
    """Inertia scale s on z and s ** search.lateral_scale_exponent on x and y: a stiff contact
    on the countersink's cone pulls the bolt in sideways no faster than the slowed z follows
    the floor down (so the touch-down estimate and the search see the floor's stiffness)."""
    lateral = s**sm.cfg.search.lateral_scale_exponent
    return (lateral, lateral, s, 1.0, 1.0, 1.0)


def height_above_plate(sm: AssemblyStateMachine, oMtool: pin.SE3) -> float:
    """The tip's height above the nominal plate surface, along its normal [m]."""
    n, o, p = sm.oMhole.rotation[:, 2], sm.oMhole.translation, oMtool.translation
    return float(n[0] * (p[0] - o[0]) + n[1] * (p[1] - o[1]) + n[2] * (p[2] - o[2]))


def update_contact(sm: AssemblyStateMachine, st: ContactState, r: Reading) -> Step:
    c = sm.cfg.contact
    fz_goal = sm.cfg.gains.desired_wrench[2]
    if math.isnan(sm.metrics["contact_stiffness_N_m"]):
        if not st.slow and height_above_plate(sm, r.oMtool) <= c.slow_zone_m:
            st.slow = True
            sm.out.inertia_scale = stiff_scale(sm, _seek_scale(sm, c.touch_speed_mps))
        _estimate_stiffness(sm, st, r, fz_goal)
    if st.touch.held(_contact_force(sm, r) >= c.detect_fraction * fz_goal, r.t, c.hold_s):
        sm.oMtask = pin.SE3(sm.out.oMref.rotation, r.oMtool.translation.copy())
        return Next(Phase.SEARCH)
    if math.dist(r.oMcmd.translation.tolist(), st.start) > c.max_travel_m:
        return Abort(Result.TIMEOUT, f"no contact within {c.max_travel_m * 1e3:g} mm")
    return None


def _contact_force(sm: AssemblyStateMachine, r: Reading) -> float:
    """The force the touch is judged by [N]: fz; on a stiff contact (z_scale > 1) the whole
    contact force |f|. A touch-down on the countersink's 45-degree cone pushes the tip sideways
    as hard as up: the x/y spring holding it off-centre takes half the load, and with x/y mass
    and damping scaled by z_scale it lets fz reach the goal only at tau = B_xy * s / K_xy
    (1 s at 5e5 N/m: seed 3 at 1e6 timed out with fz at 4.4 N). On the flat plate |f| = fz
    (x and y hold still in contact), and at the design stiffness the rule is fz, as before."""
    w = r.wrench
    if sm.z_scale <= 1.0:
        return w[2]
    return math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])


def _estimate_stiffness(
    sm: AssemblyStateMachine, st: ContactState, r: Reading, fz_goal: float
) -> None:
    """Contact stiffness from two samples of the unfiltered force in contact (above 10 % of
    the contact force) at least 2 um of travel and 30 % of the contact force apart (well above
    the sensor noise at the slow touch-down speed): k = df / dx, with no need to know
    where the touch happened. Then z mass and damping are scaled by stiffness /
    design_stiffness (>= 1) for the rest of the assembly, so that the force loop gain k / B
    stays where the base gains were tuned."""
    c = sm.cfg.contact
    f = float(r.wrench_raw[2])
    if f < 0.1 * fz_goal:
        return
    p, o, a = r.oMtool.translation.tolist(), st.start, st.axis
    travel = a[0] * (p[0] - o[0]) + a[1] * (p[1] - o[1]) + a[2] * (p[2] - o[2])
    if st.first is None:
        st.first = (travel, f)
        return
    x1, f1 = st.first
    if abs(travel - x1) < 2e-6 or f - f1 < 0.3 * fz_goal:
        return
    k = (f - f1) / (travel - x1)
    if k <= 0.0:  # noise or a bounce between the samples: start again from this one
        st.first = (travel, f)
        return
    sm.metrics["contact_stiffness_N_m"] = k
    sm.z_scale = min(max(k / c.design_stiffness_N_m, 1.0), c.max_stiffness_scale)
    sm.out.inertia_scale = stiff_scale(sm, sm.z_scale)
