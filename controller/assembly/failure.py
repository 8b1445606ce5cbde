"""The abort rule: what a failure does, by where the bolt is and what failed. Pure: two
classifiers and one table; the machine (machine.py `abort`, `hold`, `stop`) carries it out.
docs/safety.md ("Failures with a gripper") gives the reason for every row.

The rule in one line: a bolt that the thread may hold is never pulled out axially while gripped.
It is turned out (back_out) or let go of (release: turning stops, the arm holds compliant, the
gripper opens) before the arm retracts. A bolt that the thread cannot hold leaves with the arm.
The stop and the hold faults (the measurement is in doubt) end the run where it is. They never
give the gripper a new command: a valve keeps its state, and an open or close already commanded
completes.
"""

from __future__ import annotations

import enum

from .codes import THREADED, Phase, Result


class Where(enum.StrEnum):
    """Where the bolt is when the failure comes."""

    FREE = "free"  # approach .. hole_found; one-turn screwing not yet turned in: nothing holds it
    THREADED = "threaded"  # one-turn screw_in / end_of_screwing, turned in
    SCREW_OUT = "screw_out"  # one-turn screw_out
    ON_CREST = "on_crest"  # fasten backspin: on the thread's crest, turning back to the click
    ENGAGED = "engaged"  # fasten screw_in: in the thread, gripped
    REGRIP = "regrip"  # fasten: a re-grip under way (the gripper opening, open or closing)
    BACK_OUT = "back_out"  # fasten: a failed bolt being turned out
    RELEASE = "release"  # fasten: the gripper opening to leave the bolt
    RETRACT = "retract"  # one-turn retract
    RETRACT_GRIPPED = "retract_gripped"  # fasten retract with the bolt in the gripper
    RETRACT_EMPTY = "retract_empty"  # fasten retract with the gripper open (the bolt left)


class Kind(enum.StrEnum):
    """What failed (the result code, read with the phase it came in)."""

    CAP = "cap"  # force_limit: a force or torque cap, the approach's or the search's guard
    NO_CATCH = "no_catch"  # backspin: no click (no_thread_start, or the backspin timeout)
    THREAD = "thread"  # cross_thread, jam: the thread is damaged or seized
    SLIP = "slip"  # gripper_slip: the gripper cannot carry the thread's torque
    TASK = "task"  # another timeout, hole_not_found, joint_limit, workspace_limit
    LINK = "link"  # link_lost (on_link_loss = retract): nobody watches; least motion
    GRIPPER = "gripper"  # a re-grip or the release timed out: the gripper did not get there
    HOLD = "hold"  # sensor_fault, tracking_error, loop_stall: the measurement is in doubt
    STOP = "stop"  # the operator's stop


class Action(enum.StrEnum):
    RETRACT = "retract"  # retract with whatever the gripper holds
    SCREW_OUT = "screw_out"  # one-turn: turn back out within the wrist's range, then retract
    RELEASE = "release"  # stop turning, hold compliant, open the gripper, then retract
    BACK_OUT = "back_out"  # turn out by re-gripping, then retract with it (screw.on_failure)
    KEEP = "keep"  # stay in the phase: it is the safe way out already
    HOLD = "hold"  # end where it is (done); the gripper keeps its command


_R, _S, _L, _B, _K, _H = (
    Action.RETRACT,
    Action.SCREW_OUT,
    Action.RELEASE,
    Action.BACK_OUT,
    Action.KEEP,
    Action.HOLD,
)
COLUMNS = (Kind.CAP, Kind.NO_CATCH, Kind.THREAD, Kind.SLIP, Kind.TASK, Kind.LINK, Kind.GRIPPER)
# Kind.HOLD and Kind.STOP: HOLD in every row (not written out)
ROWS: dict[Where, tuple[Action, ...]] = {
    #                       cap no_catch thread slip task link gripper
    Where.FREE: (_R, _R, _R, _R, _R, _R, _R),
    Where.THREADED: (_S, _S, _S, _S, _S, _S, _S),
    Where.SCREW_OUT: (_R, _R, _R, _R, _R, _R, _R),
    Where.ON_CREST: (_L, _R, _L, _L, _L, _L, _L),
    Where.ENGAGED: (_L, _L, _B, _L, _B, _L, _L),
    Where.REGRIP: (_L, _L, _L, _L, _L, _L, _L),
    Where.BACK_OUT: (_L, _L, _L, _L, _L, _L, _L),
    Where.RELEASE: (_K, _K, _K, _K, _K, _K, _H),
    Where.RETRACT: (_H, _H, _H, _H, _H, _H, _H),
    Where.RETRACT_GRIPPED: (_L, _H, _H, _H, _H, _K, _H),
    Where.RETRACT_EMPTY: (_H, _H, _H, _H, _H, _K, _H),
}

_KINDS = {
    Result.FORCE_LIMIT: Kind.CAP,
    Result.NO_THREAD_START: Kind.NO_CATCH,
    Result.CROSS_THREAD: Kind.THREAD,
    Result.JAM: Kind.THREAD,
    Result.GRIPPER_SLIP: Kind.SLIP,
    Result.LINK_LOST: Kind.LINK,
    Result.SENSOR_FAULT: Kind.HOLD,
    Result.TRACKING_ERROR: Kind.HOLD,
    Result.LOOP_STALL: Kind.HOLD,
    Result.STOPPED: Kind.STOP,
}
_TIMEOUT_KINDS = {
    Phase.BACKSPIN: Kind.NO_CATCH,
    Phase.REGRIP: Kind.GRIPPER,
    Phase.RELEASE: Kind.GRIPPER,
}


def kind(result: Result, phase: Phase) -> Kind:
    """What failed: the result code, a timeout read by the phase it came in."""
    if result == Result.TIMEOUT:
        return _TIMEOUT_KINDS.get(phase, Kind.TASK)
    return _KINDS.get(result, Kind.TASK)


def where(phase: Phase, *, fasten: bool, turned: float, gripped: bool) -> Where:
    """Where the bolt is: the phase, the mode, the turn since screw_in began [rad] and the
    gripper command (True: closed)."""
    if fasten:
        fastening = {
            Phase.BACKSPIN: Where.ON_CREST,
            Phase.SCREW_IN: Where.ENGAGED,
            Phase.REGRIP: Where.REGRIP,
            Phase.BACK_OUT: Where.BACK_OUT,
            Phase.RELEASE: Where.RELEASE,
        }
        if phase in fastening:
            return fastening[phase]
        if phase == Phase.RETRACT:
            return Where.RETRACT_GRIPPED if gripped else Where.RETRACT_EMPTY
    if phase in THREADED and abs(turned) > 0.05:
        return Where.THREADED
    if phase == Phase.SCREW_OUT:
        return Where.SCREW_OUT
    if phase == Phase.RETRACT:
        return Where.RETRACT
    return Where.FREE


def action(at: Where, what: Kind, on_failure: str = "back_out") -> Action:
    """The abort rule. on_failure (screw.on_failure): "back_out" or "release", what a
    back-out row does."""
    if what in (Kind.HOLD, Kind.STOP):
        return Action.HOLD
    act = ROWS[at][COLUMNS.index(what)]
    if act == Action.BACK_OUT and on_failure != "back_out":
        return Action.RELEASE
    return act
