"""The assembly state machine: approach -> contact -> search -> hole_found -> screw_in ->
end_of_screwing -> screw_out -> retract -> done.

Pure: each cycle it takes the measured tool pose and the compensated, filtered wrench (tool
frame, applied convention) and returns what the admittance loop should do this cycle: a
reference pose, a mode per axis and a desired wrench (output.py). It never throws in `update`;
a failure sets a result code and leads to a safe retract (unscrewing first when the bolt is in
the thread).

Every phase is one row of the phase table (table.py): enter, update, timeout. A phase keeps
its own state object, made when it is entered (moves.py, contact.py, search.py, screwing.py);
what outlives a phase is the machine's (machine.py): the task frame (task_frame.py), frozen at
contact, and the thread (thread.py), from screw_in on.

Besides the pose, modes and wrench, the output asks for two things the cycle carries out: a
*tare* (the approach ends holding still in free space; the cycle re-estimates the sensor bias
from those readings, controller/tare.py) and an *inertia scale* per axis (mass and damping
multipliers): the contact is sought at a capped speed, the contact stiffness is estimated on
touch-down, and a stiff contact scales the z mass and damping for the rest of the assembly
(and slows the spiral) so that the force loop keeps the gain it was tuned with.
"""

from .codes import PHASE_CODES, THREADED, Abort, Next, Phase, Result
from .machine import AssemblyStateMachine, PhaseRecord
from .output import FORCE, POSITION, SPRING, AxisMode, Modes, PhaseOutput
from .table import PHASES, PhaseSpec

__all__ = [
    "FORCE",
    "PHASES",
    "PHASE_CODES",
    "POSITION",
    "SPRING",
    "THREADED",
    "Abort",
    "AssemblyStateMachine",
    "AxisMode",
    "Modes",
    "Next",
    "Phase",
    "PhaseOutput",
    "PhaseRecord",
    "PhaseSpec",
    "Result",
]
