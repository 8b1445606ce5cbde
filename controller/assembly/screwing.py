"""The threaded phases: screw_in (push and turn, everything else compliant; progress judged
per turn), end_of_screwing (torque off, keep the push) and screw_out (pull and turn back until
the thread lets go). The turned angle and the seat live in the machine's ThreadState."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from .codes import Abort, Next, Phase, Result, Step
from .fasten import regrip, slip_reason
from .hold import Hold
from .output import SCREW, push
from .reading import Reading
from .thread import ThreadState

if TYPE_CHECKING:
    from .machine import AssemblyStateMachine

TWO_PI = 2 * math.pi


def _enter_screwing(sm: AssemblyStateMachine, wrench_desired: np.ndarray) -> None:
    """Every axis force-controlled: x/y/rx/ry slowed by compliance_slowdown, z by the contact
    stiffness."""
    k = sm.cfg.screw.compliance_slowdown
    sm.out.modes = SCREW
    sm.out.inertia_scale = (k, k, sm.z_scale, k, k, 1.0)
    sm.out.wrench_desired = wrench_desired


def _stalled(sm: AssemblyStateMachine, stall: Hold, t: float) -> bool:
    """Rotation slower than stall_speed for stall_s while torque is applied."""
    sc = sm.cfg.screw
    return stall.held(abs(sm.thread.omega_z) < sc.stall_speed_rad_s, t, sc.stall_s)


# ---- screw in: push and turn; judge the axial progress per progress_check_rad -----------------
@dataclass(slots=True)
class ScrewInState:
    next_check: float  # the turned angle of the next progress check [rad]
    stall: Hold = field(default_factory=Hold)
    # fasten mode: (turned, axial position) at each check, progress judged over the last turn
    marks: list[tuple[float, float]] = field(default_factory=list)


def enter_screw_in(sm: AssemblyStateMachine, t: float, oMcmd: pin.SE3) -> ScrewInState:
    w = np.asarray(sm.cfg.gains.desired_wrench, dtype=float)
    _enter_screwing(sm, w.copy())
    fp = sm.fasten
    if fp.screw is not None and fp.resume == Phase.SCREW_IN:  # back from a re-grip
        fp.resume = None
        return fp.screw
    sm.thread = ThreadState()
    st = ScrewInState(sm.cfg.screw.progress_check_rad)
    if sm.cfg.screw.mode == "fasten":
        fp.screw = st
    return st


def _progress_window(st: ScrewInState, turned: float, s: float, s_seat: float):
    """Fasten mode: the (turned, position) one turn back, or the seat; records this check."""
    t0, s0 = 0.0, s_seat
    for tm, sm_ in st.marks:
        if tm >= turned - TWO_PI - 1e-9:
            t0, s0 = tm, sm_
            break
    st.marks.append((turned, s))
    if len(st.marks) > 64:
        del st.marks[0]
    return t0, s0


def update_screw_in(sm: AssemblyStateMachine, st: ScrewInState, r: Reading) -> Step:
    sc, th = sm.cfg.screw, sm.thread
    fasten = sc.mode == "fasten"
    s = sm.axial(r.oMtool)
    if th.s_seat is None:
        th.s_seat = s
        if fasten:
            sm.fasten.path.append((0.0, s))
    turns = th.turned / TWO_PI
    if th.turned >= st.next_check:
        st.next_check += sc.progress_check_rad
        if fasten and st.marks:
            slip = _slipped_since_last_check(sm, st, r, s)
            if slip:
                return Abort(Result.GRIPPER_SLIP, slip)
        t0, s0 = _progress_window(st, th.turned, s, th.s_seat) if fasten else (0.0, th.s_seat)
        if fasten:
            sm.fasten.path.append((th.turned, s))
        expected = sc.thread_pitch_m * (th.turned - t0) / TWO_PI
        advance = s - s0
        sm.metrics["advance_ratio"] = advance / expected
        if advance < sc.min_progress_ratio * expected:
            why = (
                f"advanced {advance * 1e3:.2f} mm in {turns - t0 / TWO_PI:.2f} turns, "
                f"expected {expected * 1e3:.2f} mm"
            )
            slip = slip_reason(sm, r)
            if slip:
                return Abort(Result.GRIPPER_SLIP, f"{why}; {slip}: the bolt slipped in the gripper")
            return Abort(Result.CROSS_THREAD, why)
    if fasten:
        return _fasten_checks(sm, st, r, turns)
    if th.turned >= sc.target_turns * TWO_PI:
        th.end_reason = "target_turns"
        return Next(Phase.END_OF_SCREWING)
    if r.q[-1] >= sm.wrist_limits[1] - sc.wrist_margin_rad:
        if th.turned >= sc.min_turns * TWO_PI:
            th.end_reason = "wrist_limit"
            return Next(Phase.END_OF_SCREWING)
        return Abort(
            Result.JOINT_LIMIT,
            f"wrist joint limit after {turns:.2f} turns (< min_turns {sc.min_turns:g})",
        )
    torque = abs(r.wrench[5])
    if torque > sc.jam_torque_Nm:
        return Abort(
            Result.JAM,
            f"thread torque {torque:.2f} N*m above {sc.jam_torque_Nm:g} N*m "
            f"after {turns:.2f} turns",
        )
    if _stalled(sm, st.stall, r.t):
        return Abort(Result.JAM, f"rotation stalled after {turns:.2f} turns with torque applied")
    return None


def _slipped_since_last_check(
    sm: AssemblyStateMachine, st: ScrewInState, r: Reading, s: float
) -> str:
    """Fasten mode: too little advance since the last check with the torque at the gripper's
    holding limit: the bolt slips in the gripper (the one-turn window would see it only after
    half a turn of slipping). "" when not."""
    sc, th = sm.cfg.screw, sm.thread
    t0, s0 = st.marks[-1]
    expected = sc.thread_pitch_m * (th.turned - t0) / TWO_PI
    advance = s - s0
    slip = slip_reason(sm, r)
    if not slip or advance >= sc.min_progress_ratio * expected:
        return ""
    return (
        f"advanced {advance * 1e3:.2f} mm in the last {th.turned - t0:.2f} rad, expected "
        f"{expected * 1e3:.2f} mm; {slip}: the bolt slipped in the gripper"
    )


def _fasten_checks(sm: AssemblyStateMachine, st: ScrewInState, r: Reading, turns: float) -> Step:
    """Fasten mode: ends on target_turns engaged or the seating torque; a re-grip when the
    wrist nears its limit; the torque and stall checks as in one-turn mode."""
    sc, th = sm.cfg.screw, sm.thread
    sm.metrics["engaged_turns"] = turns
    if th.turned >= sc.target_turns * TWO_PI:
        th.end_reason = "target_turns"
        return Next(Phase.RELEASE)
    torque = abs(r.wrench[5])
    if torque > sc.seat_torque_Nm and turns >= sc.seat_after_turns:
        th.end_reason = "seated"
        return Next(Phase.RELEASE)
    if torque > sc.jam_torque_Nm:
        return _stopped(
            sm,
            st,
            r,
            f"thread torque {torque:.2f} N*m above {sc.jam_torque_Nm:g} N*m "
            f"after {turns:.2f} turns",
        )
    if _stalled(sm, st.stall, r.t):
        return _stopped(sm, st, r, f"rotation stalled after {turns:.2f} turns with torque applied")
    lo, hi = sm.wrist_limits
    if r.q[-1] >= hi - sc.wrist_margin_rad:
        return regrip(sm, Phase.SCREW_IN, float(r.q[-1]), lo + sc.regrip_room_rad)
    return None


def _stopped(sm: AssemblyStateMachine, st: ScrewInState, r: Reading, why: str) -> Abort:
    """Fasten mode: the bolt stopped turning. Since the last progress check, did it still
    advance as the thread leads? Then it seized (jam); if it turned with too little advance it
    climbed out of the groove (cross_thread, caught between checks: a cross-threading bolt
    stalls within a fraction of a turn)."""
    sc, th = sm.cfg.screw, sm.thread
    t0, s0 = st.marks[-1] if st.marks else (0.0, th.s_seat if th.s_seat is not None else 0.0)
    turned = th.turned - t0
    if turned > 0.1:
        expected = sc.thread_pitch_m * turned / TWO_PI
        advance = sm.axial(r.oMtool) - s0
        if advance < sc.min_progress_ratio * expected:
            return Abort(
                Result.CROSS_THREAD,
                f"{why}; advanced {advance * 1e3:.2f} mm in the last {turned:.2f} rad, "
                f"expected {expected * 1e3:.2f} mm",
            )
    return Abort(Result.JAM, why)


# ---- end of screwing: torque off, keep the push, then reverse ---------------------------------
def enter_end_of_screwing(sm: AssemblyStateMachine, t: float, oMcmd: pin.SE3) -> None:
    _enter_screwing(sm, push(sm.cfg.gains.desired_wrench[2]))


def update_end_of_screwing(sm: AssemblyStateMachine, st: None, r: Reading) -> Step:
    return Next(Phase.SCREW_OUT) if r.elapsed >= sm.cfg.screw.dwell_s else None


# ---- screw out: pull and turn back until the thread lets go -----------------------------------
@dataclass(slots=True)
class ScrewOutState:
    free: Hold = field(default_factory=Hold)  # the thread no longer holds the pull
    stall: Hold = field(default_factory=Hold)


def enter_screw_out(sm: AssemblyStateMachine, t: float, oMcmd: pin.SE3) -> ScrewOutState:
    w = np.asarray(sm.cfg.gains.desired_wrench, dtype=float)
    _enter_screwing(sm, -w)
    return ScrewOutState()


def update_screw_out(sm: AssemblyStateMachine, st: ScrewOutState, r: Reading) -> Step:
    """Released when the thread stops holding the pull (|fz| falls below 30 % of it) near
    the start angle, with the tip above the seat: then the bolt is free."""
    sc, th = sm.cfg.screw, sm.thread
    s = sm.axial(r.oMtool)
    seat = th.s_seat if th.s_seat is not None else s
    pull = sm.cfg.gains.desired_wrench[2]
    free = r.wrench[2] > -0.3 * pull and s < seat and th.turned < 0.25 * TWO_PI
    if st.free.held(free, r.t, 0.1):
        return Next(Phase.RETRACT)
    if th.turned < -sc.reverse_turn_margin * TWO_PI:
        return Abort(Result.JAM, "the bolt did not come out of the thread")
    if r.q[-1] <= sm.wrist_limits[0] + sc.wrist_margin_rad:
        return Abort(Result.JOINT_LIMIT, "wrist joint limit while screwing out")
    if _stalled(sm, st.stall, r.t):
        return Abort(Result.JAM, "rotation stalled while screwing out")
    return None
