"""back_out (fasten mode, screw.on_failure = "back_out"): a failed bolt in the thread is turned
out by reverse ratcheting, as a fitter backs out a cross-threaded bolt at once. It turns back
under a light pull; near the wrist's lower limit it re-grips (open, turn the wrist forward with
the bolt left in the thread, close) and goes on, until the thread lets go at the seat; then the
arm retracts with the bolt.

Every progress_check_rad of turning back, the last turn is judged against the way in
(FastenProgress.path, recorded at screw_in's checks): the bolt must come back up at least
min_progress_ratio of what it went down over the same angles. A damaged thread that took the
bolt in at a short lead gives it back at the same short lead, and so it passes. A bolt that
turns without coming up (slipping in the gripper, or the thread stripped) does not. A failure
here goes to release (failure.py): the gripper opens and the bolt stays in the hole, and the
summary says so.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from .codes import Abort, Next, Phase, Result, Step
from .fasten import regrip, screwing_output, slip_reason
from .hold import Hold
from .reading import Reading

if TYPE_CHECKING:
    from .machine import AssemblyStateMachine

TWO_PI = 2 * math.pi


@dataclass(slots=True)
class BackOutState:
    turned0: float  # the turned angle when backing out began [rad]
    next_check: float  # the turned angle of the next progress check (it decreases) [rad]
    marks: list[tuple[float, float]] = field(default_factory=list)  # (turned, axial) [rad, m]
    free: Hold = field(default_factory=Hold)  # the thread no longer holds the pull
    stall: Hold = field(default_factory=Hold)


def way_in(path: list[tuple[float, float]], turned: float) -> float:
    """The axial position [m] the way in had at `turned` [rad] (linear between the recorded
    checks, held beyond them). path: (turned, axial), turned increasing."""
    if turned <= path[0][0]:
        return path[0][1]
    for (t0, s0), (t1, s1) in itertools.pairwise(path):
        if turned <= t1:
            return s0 if t1 <= t0 else s0 + (s1 - s0) * (turned - t0) / (t1 - t0)
    return path[-1][1]


def enter_back_out(sm: AssemblyStateMachine, t: float, oMcmd: pin.SE3) -> BackOutState:
    w = np.asarray(sm.cfg.gains.desired_wrench, dtype=float)
    screwing_output(sm, -w)  # pull and turn back, as screw_out
    sm.gripper_cmd = True
    fp = sm.fasten
    if fp.back is not None and fp.resume == Phase.BACK_OUT:  # back from a re-grip
        fp.resume = None
        return fp.back
    turned = sm.thread.turned
    fp.back = BackOutState(turned, turned - sm.cfg.screw.progress_check_rad)
    return fp.back


def _fail(sm: AssemblyStateMachine, result: Result, why: str) -> Abort:
    return Abort(result, f"backing out: {why}")  # the machine keeps it as back_out_failure


def update_back_out(sm: AssemblyStateMachine, st: BackOutState, r: Reading) -> Step:
    sc, th, fp = sm.cfg.screw, sm.thread, sm.fasten
    s = sm.axial(r.oMtool)
    if not st.marks:  # the first cycle: where the failure left it, measured
        if not fp.path:
            fp.path.append((0.0, th.s_seat if th.s_seat is not None else s))
        if th.turned > fp.path[-1][0]:
            fp.path.append((th.turned, s))
        st.marks.append((th.turned, s))
    seat = fp.path[0][1]
    sm.metrics["backed_out_turns"] = (st.turned0 - th.turned) / TWO_PI
    pull = sm.cfg.gains.desired_wrench[2]
    # free: no pull held, above the seat, and back past the thread's start by
    # back_out_clear_rad (in the start ramp's play the force is zero while the thread still holds)
    free = r.wrench[2] > -0.3 * pull and s < seat and th.turned < -sc.back_out_clear_rad
    if st.free.held(free, r.t, 0.1):
        return Next(Phase.RETRACT)
    if th.turned <= st.next_check:
        st.next_check -= sc.progress_check_rad
        window = next((m for m in st.marks if m[0] <= th.turned + TWO_PI + 1e-9), st.marks[0])
        st.marks.append((th.turned, s))
        expected = way_in(fp.path, window[0]) - way_in(fp.path, th.turned)
        retreat = window[1] - s
        if retreat < sc.min_progress_ratio * expected:
            why = (
                f"came back {retreat * 1e3:.2f} mm in {(window[0] - th.turned) / TWO_PI:.2f} "
                f"turns, the way in went {expected * 1e3:.2f} mm"
            )
            slip = slip_reason(sm, r)
            if slip:
                return _fail(sm, Result.GRIPPER_SLIP, f"{why}; {slip}")
            return _fail(sm, Result.CROSS_THREAD, why)
    if th.turned < -sc.reverse_turn_margin * TWO_PI:
        return _fail(sm, Result.JAM, "the bolt did not come out of the thread")
    if st.stall.held(th.omega_z > -sc.stall_speed_rad_s, r.t, sc.stall_s):
        return _fail(sm, Result.JAM, "rotation stalled")
    lo, hi = sm.wrist_limits
    if r.q[-1] <= lo + sc.wrist_margin_rad:
        return regrip(sm, Phase.BACK_OUT, float(r.q[-1]), hi - sc.regrip_room_rad)
    return None
