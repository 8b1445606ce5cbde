"""What the state machine says: its phases, its result codes, and what a phase's update asks
for next (go on to a phase, or fail with a result)."""

from __future__ import annotations

import enum
from typing import NamedTuple, TypeAlias

import pinocchio as pin


class Phase(enum.StrEnum):
    IDLE = "idle"
    APPROACH = "approach"
    CONTACT = "contact"
    SEARCH = "search"
    HOLE_FOUND = "hole_found"
    SCREW_IN = "screw_in"
    END_OF_SCREWING = "end_of_screwing"
    SCREW_OUT = "screw_out"
    RETRACT = "retract"
    DONE = "done"
    # fasten mode (screw.mode = "fasten"); after done, so the older phase codes stay
    BACKSPIN = "backspin"  # turn back under a light push until the click: the thread start
    REGRIP = "regrip"  # open the gripper, turn the wrist back, close again
    RELEASE = "release"  # open the gripper and leave the bolt in the thread
    BACK_OUT = "back_out"  # a failed bolt turned out of the thread by re-gripping (ratchet)


PHASE_CODES = {p: i for i, p in enumerate(Phase)}

# the bolt is in the thread: a failure backs it out (screw_out) before the retract
THREADED = (Phase.SCREW_IN, Phase.END_OF_SCREWING)
# the wrist turns the bolt: the machine integrates the rotation about tool z every cycle
TURNING = (
    Phase.SCREW_IN,
    Phase.END_OF_SCREWING,
    Phase.SCREW_OUT,
    Phase.BACKSPIN,
    Phase.BACK_OUT,
)


class Result(enum.StrEnum):
    NONE = ""
    OK = "ok"
    HOLE_NOT_FOUND = "hole_not_found"
    CROSS_THREAD = "cross_thread"
    JAM = "jam"
    FORCE_LIMIT = "force_limit"
    TIMEOUT = "timeout"
    JOINT_LIMIT = "joint_limit"
    SENSOR_FAULT = "sensor_fault"
    TRACKING_ERROR = "tracking_error"
    LOOP_STALL = "loop_stall"
    WORKSPACE_LIMIT = "workspace_limit"
    STOPPED = "stopped"
    LINK_LOST = "link_lost"  # the operator link was lost and on_link_loss = "retract"
    NO_THREAD_START = "no_thread_start"  # fasten: no click turning back (no thread there)
    DRIVE_FAULT = "drive_fault"  # a joint drive faulted, left operation or does not follow
    BUS_FAULT = "bus_fault"  # the fieldbus: working counter, lost frames, a slave out of OP
    GRIPPER_FAULT = "gripper_fault"  # the gripper's closed sensor did not follow its valve
    GRIPPER_SLIP = "gripper_slip"  # the tool turned, the bolt did not: it slipped in the gripper


class Next(NamedTuple):
    """Go on to `phase`, starting from `oMcmd` (None: this cycle's commanded pose)."""

    phase: Phase
    oMcmd: pin.SE3 | None = None


class Abort(NamedTuple):
    """Fail with `result`: the machine does what the abort rule (failure.py) says."""

    result: Result
    reason: str


Step: TypeAlias = Next | Abort | None  # what a phase's update returns: None stays in the phase
