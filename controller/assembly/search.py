"""Finding the hole: the spiral search in the task plane keeping fz (a held drop in z is the
hole), then hole_found, with x and y free so that the chamfer centres the bolt until it is
seated."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from ..config import SearchConfig
from ..spiral import ArchimedeanSpiral, ConstantSpeedSpiral, Spiral, check_pitch
from .codes import Abort, Next, Phase, Result, Step
from .contact import stiff_scale
from .hold import Hold
from .output import CENTRE, SEEK, push, z_scale
from .reading import Reading

if TYPE_CHECKING:
    from .machine import AssemblyStateMachine

TWO_PI = 2 * math.pi


def make_spiral(s: SearchConfig) -> Spiral:
    """The configured spiral; raises SpiralPitchError if its pitch is too coarse for the
    capture radius."""
    spiral: Spiral
    if s.spiral == "constant_speed":
        spiral = ConstantSpeedSpiral(s.pitch_m, s.path_speed_mps)
    else:
        v = s.pitch_m * s.angular_speed_rad_s / TWO_PI
        spiral = ArchimedeanSpiral(v, s.angular_speed_rad_s)
    check_pitch(spiral, s.capture_radius_m)
    return spiral


# ---- search: spiral in the task plane, keep fz; a held drop in z is the hole ------------------
@dataclass(slots=True)
class SearchState:
    oMtask: pin.SE3  # the task frame the spiral runs in (frozen at contact)
    rate: float  # spiral time per second: a stiff contact slows the spiral so z can follow
    t_last: float  # the last cycle's time [s]
    t0: float  # when the search began [s]
    tau: float = 0.0  # spiral time; stops while a drop is being confirmed [s]
    s_top: float = 0.0  # highest tip position seen (axial): the plate level [m]
    backwards: bool = False  # the spiral runs back towards its centre
    went_back: bool = False  # it has done so once (touched down in the hole)
    drop: Hold = field(default_factory=Hold)  # a drop below the plate level held


def enter_search(sm: AssemblyStateMachine, t: float, oMcmd: pin.SE3) -> SearchState:
    oMtask = sm.oMtask
    assert oMtask is not None  # contact froze it
    sm.out.modes = SEEK
    sm.out.inertia_scale = stiff_scale(sm, sm.z_scale)
    sm.out.wrench_desired = push(sm.cfg.gains.desired_wrench[2])
    sm.out.oMref = oMtask.copy()
    # a stiff contact slows the z loop (z_scale): the spiral slows so that z can follow
    rate = sm.z_scale**-sm.cfg.search.stiffness_slowdown_exponent
    return SearchState(oMtask, rate, t, t)


def update_search(sm: AssemblyStateMachine, st: SearchState, r: Reading) -> Step:
    """The drop is measured from the highest point seen, not from the contact point: if
    the bolt touched down inside the countersink, it climbs onto the plate as the spiral
    moves out; that climb says the hole was at the start, so the spiral runs back."""
    s = sm.cfg.search
    axial = sm.axial(r.oMtool)
    if axial < st.s_top:
        st.s_top = axial
    drop = axial - st.s_top
    if not st.went_back and -st.s_top > s.drop_m:
        st.backwards = st.went_back = True  # touched down in the hole: go back
    dt = (r.t - st.t_last) * st.rate
    st.t_last = r.t
    if sm.z_scale > 1.0 and r.wrench[2] < s.contact_guard_fraction * sm.cfg.gains.desired_wrench[2]:
        dt = 0.0  # stiff contact: the spiral waits until the slow z loop touches again
    if drop <= s.drop_m:  # the spiral waits while a drop is being confirmed
        st.tau += -dt if st.backwards else dt
        if st.tau < 0.0:
            st.tau, st.backwards = 0.0, False
    if st.drop.held(drop > s.drop_m, r.t, s.hold_s):
        sm.metrics["search_time_s"] = r.t - st.t0
        sm.located_hole_task = sm.task_xy(r.oMtool)
        return Next(Phase.HOLE_FOUND)
    x, y = sm.spiral.position(st.tau)
    radius = math.hypot(x, y)
    sm.metrics["spiral_radius_m"] = radius
    if radius > s.max_radius_m:
        return Abort(Result.HOLE_NOT_FOUND, f"no hole within {s.max_radius_m * 1e3:g} mm")
    if math.hypot(r.wrench[0], r.wrench[1]) > s.lateral_force_cap_N:
        return Abort(Result.FORCE_LIMIT, "lateral force cap exceeded during the search")
    # the spiral point (x, y, 0) of the task plane, in base coordinates
    sm.out.oMref.translation = st.oMtask.act(np.array([x, y, 0.0]))
    return None


# ---- hole found: X/Y free so the chamfer centres the bolt; wait until it is seated -----------
@dataclass(slots=True)
class HoleFoundState:
    s_prev: float | None = None  # the last cycle's axial position [m]
    speed_f: float = 1.0  # axial speed, low-passed [m/s]
    seated: Hold = field(default_factory=Hold)  # the speed held low


def enter_hole_found(sm: AssemblyStateMachine, t: float, oMcmd: pin.SE3) -> HoleFoundState:
    sm.out.modes = CENTRE
    sm.out.inertia_scale = z_scale(sm.z_scale)
    sm.out.wrench_desired = push(sm.cfg.gains.desired_wrench[2])
    return HoleFoundState()


def update_hole_found(sm: AssemblyStateMachine, st: HoleFoundState, r: Reading) -> Step:
    h = sm.cfg.hole_found
    s = sm.axial(r.oMtool)
    speed = 0.0 if st.s_prev is None else abs(s - st.s_prev) / sm.cfg.dt
    st.s_prev = s
    st.speed_f = 0.98 * st.speed_f + 0.02 * speed
    if st.seated.held(st.speed_f < h.settle_speed_mps and r.elapsed > 0.1, r.t, h.settle_s):
        return Next(Phase.SCREW_IN)
    return None
