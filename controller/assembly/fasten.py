"""The fasten mode's own phases (screw.mode = "fasten"): backspin (turn back under a light push
until the click shows the thread start), regrip (open the gripper, turn the wrist back while the
bolt stays in the thread, close again: the ratchet that lets a wrist of about one turn run a bolt
down several) and release (stop turning, hold compliant, open the gripper and leave the bolt in).
What outlives them is the machine's FastenProgress. screw_in's fasten checks live in
screwing.py, backing a failed bolt out in back_out.py, what a failure does in failure.py.

The fitter's trick (anchors 3): turning a bolt backwards, its thread start drops over the
hole's thread start once per turn (the click); from there, forward turning engages at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from .codes import Abort, Next, Phase, Result, Step
from .hold import Hold
from .output import ALL_POSITION, RETRACT, SCREW
from .reading import Reading
from .thread import ThreadState

if TYPE_CHECKING:
    from .machine import AssemblyStateMachine

TWO_PI = 2 * math.pi


@dataclass(slots=True)
class FastenProgress:
    """What the fasten phases share across re-grips."""

    clicked: bool = False  # the backspin found the thread start
    backspin_rad: float = math.nan  # how far it turned back to the click [rad]
    regrips: int = 0
    resume: Phase | None = None  # the phase a re-grip in progress goes back to
    regrip_delta: float = 0.0  # the wrist turn of that re-grip [rad]
    backspin: Any = None  # the BackspinState kept across a re-grip
    screw: Any = None  # the ScrewInState kept across a re-grip
    gripper_closed: bool = True  # the gripper command (machine.gripper_cmd)
    # the way in: (turned, axial position) at each of screw_in's checks [rad, m]
    path: list[tuple[float, float]] = field(default_factory=list)
    back: Any = None  # the BackOutState kept across a re-grip
    back_out_failure: str = ""  # why backing out failed ("" : it did not, or did not run)


def fasten(sm: AssemblyStateMachine) -> bool:
    return sm.cfg.screw.mode == "fasten"


def route(sm: AssemblyStateMachine, phase: Phase) -> Phase:
    """In fasten mode screw_in comes after the click: hole_found goes to backspin first."""
    if phase == Phase.SCREW_IN and fasten(sm) and not sm.fasten.clicked:
        return Phase.BACKSPIN
    return phase


def slip_reason(sm: AssemblyStateMachine, r: Reading) -> str:
    """The torque about tool z is at the gripper's holding limit (screw.grip_torque_per_N_m *
    the measured grip force, slip_fraction of it or more): a turn that made no progress slipped
    in the gripper (the tool turned, the bolt did not). "" when not, or not measured."""
    sc = sm.cfg.screw
    limit = sc.grip_torque_per_N_m * r.gripper_force_N
    torque = abs(r.wrench[5])
    if not limit > 0.0 or torque < sc.slip_fraction * limit:  # NaN: not measured
        return ""
    return f"|tz| {torque:.3f} N*m at the gripper's holding torque {limit:.3f} N*m"


def regrip(sm: AssemblyStateMachine, resume: Phase, q_wrist: float, q_goal: float) -> Next:
    """Go to regrip, turning the wrist from q_wrist to q_goal, then back to `resume`."""
    sm.fasten.resume = resume
    sm.fasten.regrip_delta = q_goal - q_wrist
    return Next(Phase.REGRIP)


def screwing_output(sm: AssemblyStateMachine, wrench: np.ndarray) -> None:
    k = sm.cfg.screw.compliance_slowdown
    sm.out.modes = SCREW
    sm.out.inertia_scale = (k, k, sm.z_scale, k, k, 1.0)
    sm.out.wrench_desired = wrench


# ---- backspin: turn back under a light push until the axial drop -----------------------------
@dataclass(slots=True)
class BackspinState:
    s_top: float = math.inf  # the highest the tip has been (least travel into the hole) [m]
    click: Hold = field(default_factory=Hold)
    falling: bool = False  # the push lost its support: the turn waits for the bolt to land


def enter_backspin(sm: AssemblyStateMachine, t: float, oMcmd: pin.SE3) -> BackspinState:
    sc = sm.cfg.screw
    w = np.zeros(6)
    w[2], w[5] = sc.backspin_force_N, -sc.backspin_torque_Nm
    screwing_output(sm, w)
    sm.gripper_cmd = True
    fp = sm.fasten
    if fp.backspin is None or fp.resume != Phase.BACKSPIN:
        sm.thread = ThreadState()
        fp.backspin = BackspinState()
    fp.resume = None
    return fp.backspin


def update_backspin(sm: AssemblyStateMachine, st: BackspinState, r: Reading) -> Step:
    sc, fp = sm.cfg.screw, sm.fasten
    s = sm.axial(r.oMtool)
    if r.elapsed > 0.2:  # past the change from the seating push to the light one
        st.s_top = min(st.s_top, s)
        _wait_while_falling(sm, st, r.wrench[2])
    if st.click.held(s - st.s_top > sc.click_drop_m, r.t, sc.click_hold_s):
        fp.clicked = True
        fp.backspin_rad = -sm.thread.turned
        sm.metrics["thread_start_backspin_deg"] = math.degrees(fp.backspin_rad)
        return Next(Phase.SCREW_IN)
    if -sm.thread.turned > sc.max_backspin_turns * TWO_PI:
        return Abort(
            Result.NO_THREAD_START,
            f"no click in {sc.max_backspin_turns:g} turns back (no axial drop over "
            f"{sc.click_drop_m * 1e3:.2f} mm)",
        )
    lo, hi = sm.wrist_limits
    if r.q[-1] <= lo + sc.wrist_margin_rad:
        return regrip(sm, Phase.BACKSPIN, float(r.q[-1]), hi - sc.regrip_room_rad)
    return None


def _wait_while_falling(sm: AssemblyStateMachine, st: BackspinState, fz: float) -> None:
    """The push unloaded (the bolt dropping off the crest, the click): stop turning back until
    it lands, else it turns on past the thread start before a stiff contact's slowed z loop has
    let it fall the click depth, and rides back up onto the crest (anchors 3: the fitter stops
    at the click). Hysteresis between 0.5 and 0.8 of the push."""
    push = sm.cfg.screw.backspin_force_N
    if fz < 0.5 * push:
        st.falling = True
    elif fz > 0.8 * push:
        st.falling = False
    sm.out.wrench_desired[5] = 0.0 if st.falling else -sm.cfg.screw.backspin_torque_Nm


# ---- regrip: open, turn the wrist back with the bolt left in the thread, close -----------------
@dataclass(slots=True)
class RegripState:
    start: pin.SE3  # the commanded pose when the re-grip began
    delta: float  # wrist turn about tool z [rad]
    duration: float  # of the turn [s]
    stage: str = "open"  # open -> turn -> close
    t_stage: float = math.nan  # when the stage's condition was first met [s]


def enter_regrip(sm: AssemblyStateMachine, t: float, oMcmd: pin.SE3) -> RegripState:
    sm.out.modes = ALL_POSITION
    sm.gripper_cmd = False
    delta = sm.fasten.regrip_delta
    return RegripState(oMcmd.copy(), delta, abs(delta) / sm.cfg.screw.regrip_speed_rad_s)


def _smoothstep(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u * u * (3 - 2 * u)


def update_regrip(sm: AssemblyStateMachine, st: RegripState, r: Reading) -> Step:
    settle = sm.cfg.screw.grip_settle_s
    if st.stage == "open":
        if not r.gripper_closed and math.isnan(st.t_stage):
            st.t_stage = r.t
        if not math.isnan(st.t_stage) and r.t - st.t_stage >= settle:
            st.stage, st.t_stage = "turn", r.t
        return None
    if st.stage == "turn":
        u = _smoothstep((r.t - st.t_stage) / st.duration)
        turn = pin.SE3(pin.exp3(np.array([0.0, 0.0, st.delta * u])), np.zeros(3))
        sm.out.oMref = st.start * turn
        if r.t - st.t_stage >= st.duration + 0.05:
            sm.gripper_cmd = True
            st.stage, st.t_stage = "close", math.nan
        return None
    if r.gripper_closed and math.isnan(st.t_stage):
        st.t_stage = r.t
    if not math.isnan(st.t_stage) and r.t - st.t_stage >= settle:
        fp = sm.fasten
        fp.regrips += 1
        sm.metrics["regrips"] = float(fp.regrips)
        assert fp.resume is not None  # regrip() set it
        return Next(fp.resume)
    return None


# ---- release: open the gripper, leave the bolt in the thread -----------------------------------
@dataclass(slots=True)
class ReleaseState:
    t_open: float = math.nan  # when the gripper reported open [s]


def enter_release(sm: AssemblyStateMachine, t: float, oMcmd: pin.SE3) -> ReleaseState:
    """Stop turning and hold while the gripper opens: the retract's stance without its motion
    (x, y, rx, ry compliant at zero force, slowed as in screwing; the wrist's roll a spring; z
    held in position, so that a glitch of the sensor cannot move the arm along a bolt still
    gripped in the thread: the opening gripper is what takes the load off)."""
    k = sm.cfg.screw.compliance_slowdown
    sm.out.modes = RETRACT
    sm.out.inertia_scale = (k, k, sm.z_scale, k, k, 1.0)
    sm.out.wrench_desired = np.zeros(6)
    sm.gripper_cmd = False
    return ReleaseState()


def update_release(sm: AssemblyStateMachine, st: ReleaseState, r: Reading) -> Step:
    if not r.gripper_closed and math.isnan(st.t_open):
        st.t_open = r.t
    if not math.isnan(st.t_open) and r.t - st.t_open >= sm.cfg.screw.grip_settle_s:
        return Next(Phase.RETRACT)
    return None
