"""What a paused phase holds (the operator link was lost, docs/link-protocol.md): the compliant
hold at the current reference, with no new motion.

A pause keeps the phase's modes, reference and inertia scales, except that every FORCE axis
becomes a SPRING about where it is now (a force axis has no rest position: held as a force
it would keep moving, e.g. seeking the plate) and is asked for the wrench measured at the pause,
so that it neither pushes further nor lets go (the contact force is kept). The phase's own
update is not called, so its reference stops where it was (no new spiral point, no approach
step), and its clocks stand still (the machine's phase clock excludes the pause). In the
turning phases the torque about tool z is set to zero as well: the bolt is not turned further.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .output import FORCE, SPRING, PhaseOutput

if TYPE_CHECKING:
    from .machine import AssemblyStateMachine

RZ = 5  # the axis that turns the bolt (AXES order)


def hold_still(sm: AssemblyStateMachine, out: PhaseOutput, wrench: np.ndarray) -> PhaseOutput:
    """The paused output of a phase that does not turn the bolt."""
    desired = np.array(out.wrench_desired, dtype=float)
    modes = []
    for i, mode in enumerate(out.modes):
        if mode == FORCE:
            desired[i] = float(wrench[i])
            mode = SPRING
        modes.append(mode)
    return PhaseOutput(out.oMref.copy(), tuple(modes), desired, out.inertia_scale, out.tare)


def hold_thread(sm: AssemblyStateMachine, out: PhaseOutput, wrench: np.ndarray) -> PhaseOutput:
    """The paused output of a phase that turns the bolt: as hold_still, no torque about z."""
    held = hold_still(sm, out, wrench)
    held.wrench_desired[RZ] = 0.0
    return held


@dataclass(slots=True)
class PauseClock:
    """The machine's pauses: the phase clock is robot time minus the time spent paused."""

    paused_s: float = 0.0  # time spent paused so far [s]
    since: float | None = None  # robot time the pause in progress began; None: not paused
    resume_out: PhaseOutput | None = None  # the phase's own output, given back at the end
    records: list[dict] = field(default_factory=list)  # {"phase", "t_start", "t_end"} [s]

    def begin(self, t: float, phase: str, out: PhaseOutput) -> None:
        self.since, self.resume_out = t, out
        self.records.append({"phase": phase, "t_start": t, "t_end": None})

    def end(self, t: float) -> PhaseOutput:
        """End the pause at robot time t; returns the phase's own output."""
        assert self.since is not None and self.resume_out is not None  # begin() was called
        out = self.resume_out
        self.paused_s += t - self.since
        self.since, self.resume_out = None, None
        self.records[-1]["t_end"] = t
        return out
