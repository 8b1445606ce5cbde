"""The phase table: for every phase, what entering it does, what one cycle in it does, and its
time limit from the configuration. The machine dispatches through this table only.

- enter(machine, t, oMcmd) -> state: sets the phase's output (modes, desired wrench, inertia
  scale) and returns the phase's own state object (None when it keeps none);
- update(machine, state, reading) -> Step: one cycle; returns Next(phase) or Abort(result,
  reason) to leave the phase, None to stay;
- timeout(config.timeouts) -> seconds: the phase aborts with `timeout` beyond it; None: no
  limit (idle and done);
- pause(machine, output, wrench) -> output: what the phase holds while the run is paused (the
  operator link was lost, pause.py); None: the phase cannot be paused (idle and done: nothing
  moves).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import pinocchio as pin

from ..config import PhaseTimeouts
from .back_out import enter_back_out, update_back_out
from .codes import Phase, Result, Step
from .contact import enter_contact, update_contact
from .fasten import (
    enter_backspin,
    enter_regrip,
    enter_release,
    update_backspin,
    update_regrip,
    update_release,
)
from .moves import enter_approach, enter_retract, update_approach, update_retract
from .output import ALL_POSITION, PhaseOutput
from .pause import hold_still, hold_thread
from .reading import Reading
from .screwing import (
    enter_end_of_screwing,
    enter_screw_in,
    enter_screw_out,
    update_end_of_screwing,
    update_screw_in,
    update_screw_out,
)
from .search import enter_hole_found, enter_search, update_hole_found, update_search

if TYPE_CHECKING:
    from .machine import AssemblyStateMachine

Enter = Callable[["AssemblyStateMachine", float, pin.SE3], Any]
Update = Callable[["AssemblyStateMachine", Any, Reading], Step]
Timeout = Callable[[PhaseTimeouts], float]
Pause = Callable[["AssemblyStateMachine", PhaseOutput, Any], PhaseOutput]


@dataclass(frozen=True, slots=True)
class PhaseSpec:
    enter: Enter
    update: Update
    timeout: Timeout | None
    pause: Pause | None = None


def _no_state(sm: AssemblyStateMachine, t: float, oMcmd: pin.SE3) -> None:
    return None


def _update_idle(sm: AssemblyStateMachine, st: None, r: Reading) -> Step:
    sm.out.oMref = r.oMcmd
    return None


def _enter_done(sm: AssemblyStateMachine, t: float, oMcmd: pin.SE3) -> None:
    """Close the record (done ends where it begins); a run that did not fail succeeded."""
    sm.history[-1].t_end = sm.history[-1].t_start  # robot time (t is the phase clock)
    if sm.result == Result.NONE:
        sm.result = Result.OK
    if "regrips" in sm.metrics:  # fasten mode: let go of it (in the hole), or still held
        sm.metrics["bolt_left_in_hole"] = 0.0 if sm.gripper_cmd else 1.0


def _update_done(sm: AssemblyStateMachine, st: None, r: Reading) -> Step:
    sm.out.modes = ALL_POSITION
    return None


PHASES: dict[Phase, PhaseSpec] = {
    Phase.IDLE: PhaseSpec(_no_state, _update_idle, None),
    Phase.APPROACH: PhaseSpec(
        enter_approach, update_approach, lambda to: to.approach_s, hold_still
    ),
    Phase.CONTACT: PhaseSpec(enter_contact, update_contact, lambda to: to.contact_s, hold_still),
    Phase.SEARCH: PhaseSpec(enter_search, update_search, lambda to: to.search_s, hold_still),
    Phase.HOLE_FOUND: PhaseSpec(
        enter_hole_found, update_hole_found, lambda to: to.hole_found_s, hold_still
    ),
    Phase.SCREW_IN: PhaseSpec(
        enter_screw_in, update_screw_in, lambda to: to.screw_in_s, hold_thread
    ),
    Phase.END_OF_SCREWING: PhaseSpec(
        enter_end_of_screwing,
        update_end_of_screwing,
        lambda to: to.end_of_screwing_s,
        hold_thread,
    ),
    Phase.SCREW_OUT: PhaseSpec(
        enter_screw_out, update_screw_out, lambda to: to.screw_out_s, hold_thread
    ),
    Phase.RETRACT: PhaseSpec(enter_retract, update_retract, lambda to: to.retract_s, hold_still),
    Phase.DONE: PhaseSpec(_enter_done, _update_done, None),
    # fasten mode
    Phase.BACKSPIN: PhaseSpec(
        enter_backspin, update_backspin, lambda to: to.backspin_s, hold_thread
    ),
    Phase.REGRIP: PhaseSpec(enter_regrip, update_regrip, lambda to: to.regrip_s, hold_still),
    Phase.RELEASE: PhaseSpec(enter_release, update_release, lambda to: to.release_s, hold_still),
    Phase.BACK_OUT: PhaseSpec(
        enter_back_out, update_back_out, lambda to: to.back_out_s, hold_thread
    ),
}
