"""The phase table: for every phase, what entering it does, what one cycle in it does, and its
time limit from the configuration. The machine dispatches through this table only.

- enter(machine, t, oMcmd) -> state: sets the phase's output (modes, desired wrench, inertia
  scale) and returns the phase's own state object (None when it keeps none);
- update(machine, state, reading) -> Step: one cycle; returns Next(phase) or Abort(result,
  reason) to leave the phase, None to stay;
- timeout(config.timeouts) -> seconds: the phase aborts with `timeout` beyond it; None: no
  limit (idle and done).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import pinocchio as pin

from ..config import PhaseTimeouts
from .codes import Phase, Result, Step
from .contact import enter_contact, update_contact
from .moves import enter_approach, enter_retract, update_approach, update_retract
from .output import ALL_POSITION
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


@dataclass(frozen=True, slots=True)
class PhaseSpec:
    enter: Enter
    update: Update
    timeout: Timeout | None


def _no_state(sm: AssemblyStateMachine, t: float, oMcmd: pin.SE3) -> None:
    return None


def _update_idle(sm: AssemblyStateMachine, st: None, r: Reading) -> Step:
    sm.out.oMref = r.oMcmd
    return None


def _enter_done(sm: AssemblyStateMachine, t: float, oMcmd: pin.SE3) -> None:
    """Close the record; a run that did not fail succeeded."""
    sm.history[-1].t_end = t
    if sm.result == Result.NONE:
        sm.result = Result.OK


def _update_done(sm: AssemblyStateMachine, st: None, r: Reading) -> Step:
    sm.out.modes = ALL_POSITION
    return None


PHASES: dict[Phase, PhaseSpec] = {
    Phase.IDLE: PhaseSpec(_no_state, _update_idle, None),
    Phase.APPROACH: PhaseSpec(enter_approach, update_approach, lambda to: to.approach_s),
    Phase.CONTACT: PhaseSpec(enter_contact, update_contact, lambda to: to.contact_s),
    Phase.SEARCH: PhaseSpec(enter_search, update_search, lambda to: to.search_s),
    Phase.HOLE_FOUND: PhaseSpec(enter_hole_found, update_hole_found, lambda to: to.hole_found_s),
    Phase.SCREW_IN: PhaseSpec(enter_screw_in, update_screw_in, lambda to: to.screw_in_s),
    Phase.END_OF_SCREWING: PhaseSpec(
        enter_end_of_screwing, update_end_of_screwing, lambda to: to.end_of_screwing_s
    ),
    Phase.SCREW_OUT: PhaseSpec(enter_screw_out, update_screw_out, lambda to: to.screw_out_s),
    Phase.RETRACT: PhaseSpec(enter_retract, update_retract, lambda to: to.retract_s),
    Phase.DONE: PhaseSpec(_enter_done, _update_done, None),
}
