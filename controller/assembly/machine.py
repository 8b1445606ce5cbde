"""AssemblyStateMachine: runs the phase table (table.py) and keeps what outlives a phase: the
result, the history, the metrics, the task frame, the contact's z gain scale and the thread.

Pause and resume (the operator link was lost): `pause` makes the phase hold (its table entry's
`pause`, pause.py) and stops calling its update; `resume` gives it back its own output. The
phases run on a *phase clock*, robot time minus the time spent paused, so their clocks (the
phase's start and timeout, the spiral's time, the held conditions) stand still during a pause
and go on from where they stopped. History, results and the returned times are robot time."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from ..config import ControllerConfig
from .codes import TURNING, Abort, Phase, Result, Step
from .failure import Action, Kind, Where, action, kind, where
from .fasten import FastenProgress, route
from .output import PhaseOutput
from .pause import PauseClock
from .reading import Reading
from .search import make_spiral
from .table import PHASES, PhaseSpec
from .task_frame import TaskFrame
from .thread import ThreadState

TWO_PI = 2 * math.pi
_ACTION_PHASES = {
    Action.RETRACT: Phase.RETRACT,
    Action.SCREW_OUT: Phase.SCREW_OUT,
    Action.RELEASE: Phase.RELEASE,
    Action.BACK_OUT: Phase.BACK_OUT,
    Action.HOLD: Phase.DONE,
}


@dataclass
class PhaseRecord:
    name: str
    t_start: float
    t_end: float | None = None


@dataclass(slots=True)
class ActivePhase:
    """The phase in progress: its table entry, its own state, when it began and its limit."""

    spec: PhaseSpec
    state: Any
    t0: float  # [s]
    timeout_s: float | None


class AssemblyStateMachine:
    def __init__(
        self, cfg: ControllerConfig, oMhole_nominal: pin.SE3, wrist_limits: tuple[float, float]
    ):
        """wrist_limits: (lower, upper) of the last joint, which turns the bolt [rad]. Raises
        SpiralPitchError if the configured spiral is too coarse for the capture radius."""
        self.cfg = cfg
        self.oMhole = oMhole_nominal
        self.wrist_limits = wrist_limits
        self.spiral = make_spiral(cfg.search)
        self.phase = Phase.IDLE
        self.result = Result.NONE
        self.reason = ""
        self.history: list[PhaseRecord] = []
        self.out = PhaseOutput(pin.SE3.Identity())
        self.metrics: dict[str, float] = {}
        self.z_scale = 1.0  # z mass and damping scale for the estimated contact stiffness
        self.thread = ThreadState()
        self.fasten = FastenProgress()  # fasten mode: the click, the re-grips, the gripper
        self._task: TaskFrame | None = None  # frozen at contact
        self._active = ActivePhase(PHASES[Phase.IDLE], None, 0.0, None)
        self._reading = Reading()  # refilled every cycle
        self._pause = PauseClock()  # the phase clock: robot time minus the pauses

    # ---- public ----------------------------------------------------------------------------
    @property
    def finished(self) -> bool:
        return self.phase == Phase.DONE

    @property
    def success(self) -> bool:
        return self.result == Result.OK

    @property
    def turned(self) -> float:
        """Rotation of the bolt about tool z since screw_in began [rad]."""
        return self.thread.turned

    @property
    def end_reason(self) -> str:
        """Why screwing ended well ("target_turns", "wrist_limit"); "" before that."""
        return self.thread.end_reason

    @property
    def gripper_cmd(self) -> bool:
        """The gripper command the backend is given (True: closed); only fasten mode opens it."""
        return self.fasten.gripper_closed

    @gripper_cmd.setter
    def gripper_cmd(self, closed: bool) -> None:
        self.fasten.gripper_closed = closed

    @property
    def paused(self) -> bool:
        return self._pause.since is not None

    @property
    def pauses(self) -> list[dict]:
        """The pauses of this run: {"phase", "t_start", "t_end"} (robot time [s])."""
        return self._pause.records

    def start(self, t: float, oMtool: pin.SE3) -> None:
        self.result, self.reason = Result.NONE, ""
        self.history.clear()
        self._pause = PauseClock()
        self.metrics = {
            "search_time_s": float("nan"),
            "turns": 0.0,
            "spiral_radius_m": 0.0,
            "contact_stiffness_N_m": float("nan"),
        }
        if self.cfg.screw.mode == "fasten":
            self.metrics.update(
                regrips=0.0, thread_start_backspin_deg=float("nan"), engaged_turns=0.0
            )
        self.z_scale = 1.0
        self.oMtask = None
        self.thread = ThreadState()
        self.fasten = FastenProgress()
        self._enter(Phase.APPROACH, t, oMtool)

    def abort(self, t: float, result: Result, reason: str, oMcmd: pin.SE3) -> None:
        """Fail with `result` (the first failure's cause is kept) and do what the abort rule
        (failure.py) says from here: retract, back out of the thread first, release the bolt
        first, keep going (the phase is the way out already) or hold."""
        if self.phase == Phase.BACK_OUT and not self.fasten.back_out_failure:
            self.fasten.back_out_failure = reason  # the summary says why the bolt was left
        if self._fail(result, reason):
            self._react(kind(result, self.phase), t, oMcmd)

    def hold(self, t: float, result: Result, reason: str, oMcmd: pin.SE3) -> None:
        """Fail and hold in place (no retract): the sensor or the drives cannot be trusted."""
        if self._fail(result, reason):
            self._react(Kind.HOLD, t, oMcmd)

    def stop(self, t: float, oMcmd: pin.SE3) -> None:
        """The operator's stop: end where it is, `stopped`; the gripper keeps its command."""
        if self.phase not in (Phase.DONE, Phase.IDLE):
            self.result, self.reason = Result.STOPPED, "stopped by the operator"
            self._react(Kind.STOP, t, oMcmd)

    @property
    def where(self) -> Where:
        """Where the bolt is, as the abort rule sees it (failure.py)."""
        fasten = self.cfg.screw.mode == "fasten"
        return where(self.phase, fasten=fasten, turned=self.thread.turned, gripped=self.gripper_cmd)

    def pause(self, t: float, wrench: np.ndarray) -> bool:
        """Hold in place, compliant, from the next update on (pause.py); wrench: this cycle's
        measured one (tool frame, applied convention), which the force axes keep. False when
        the phase cannot be paused (idle, done) or the machine is paused already."""
        hold = self._active.spec.pause
        if hold is None or self.paused:
            return False
        self._pause.begin(t, self.phase.value, self.out)
        self.out = hold(self, self.out, wrench)
        return True

    def resume(self, t: float) -> bool:
        """Go on where the pause began: the phase's own output again, its clocks shifted by the
        pause. False when not paused."""
        if not self.paused:
            return False
        self.out = self._pause.end(t)
        return True

    @property
    def oMtask(self) -> pin.SE3 | None:
        """The task frame (None before contact). Replace it, do not modify it in place: its
        origin and axes are kept as plain floats for the per-cycle arithmetic."""
        return None if self._task is None else self._task.oMtask

    @oMtask.setter
    def oMtask(self, oMtask: pin.SE3 | None) -> None:
        self._task = None if oMtask is None else TaskFrame(oMtask)

    @property
    def located_hole_task(self) -> tuple[float, float] | None:
        """Where the search found the hole, in the task plane [m] (None until then)."""
        return None if self._task is None else self._task.hole_xy

    @located_hole_task.setter
    def located_hole_task(self, xy: tuple[float, float]) -> None:
        assert self._task is not None  # the search runs in the task frame
        self._task.hole_xy = xy

    def axial(self, oMtool: pin.SE3) -> float:
        """Tip travel along the task z (into the hole) since contact [m]."""
        task = self._task
        return 0.0 if task is None else task.along(2, oMtool)

    def task_xy(self, oMtool: pin.SE3) -> tuple[float, float]:
        task = self._task
        if task is None:
            return 0.0, 0.0
        return task.along(0, oMtool), task.along(1, oMtool)

    def update(
        self,
        t: float,
        oMtool: pin.SE3,
        oMcmd: pin.SE3,
        wrench: np.ndarray,
        q: np.ndarray,
        wrench_raw: np.ndarray | None = None,
        gripper_closed: bool = True,
        gripper_force_N: float = math.nan,
    ) -> PhaseOutput:
        """One cycle. wrench: compensated, filtered, tool frame, applied convention. wrench_raw:
        the same before the filter (the touch-down stiffness estimate needs it unlagged; the
        filtered one is used when not given)."""
        if self.phase in TURNING and self.thread.turn(oMtool, self.cfg.dt):
            self.metrics["turns"] = self.thread.turned / TWO_PI
        if self._pause.since is not None:  # holding (pause.py): the phase clock stands still
            return self.out
        a = self._active
        clock = t - self._pause.paused_s  # the phase clock
        elapsed = clock - a.t0
        if a.timeout_s is not None and elapsed > a.timeout_s:
            reason = f"{self.phase.value} took longer than {a.timeout_s:g} s"
            self.abort(t, Result.TIMEOUT, reason, oMcmd)
            return self.out
        r = self._reading
        r.t, r.elapsed, r.oMtool, r.oMcmd, r.q = clock, elapsed, oMtool, oMcmd, q
        r.wrench = wrench.tolist()
        r.wrench_raw = wrench if wrench_raw is None else wrench_raw
        r.gripper_closed, r.gripper_force_N = gripper_closed, gripper_force_N
        step = a.spec.update(self, a.state, r)
        if step is not None:
            self._take(step, t, oMcmd)
        return self.out

    def phases(self) -> list[dict]:
        return [{"name": h.name, "t_start": h.t_start, "t_end": h.t_end} for h in self.history]

    # ---- transitions -----------------------------------------------------------------------
    def _take(self, step: Step, t: float, oMcmd: pin.SE3) -> None:
        if isinstance(step, Abort):
            self.abort(t, step.result, step.reason, oMcmd)
        elif step is not None:
            self._enter(step.phase, t, oMcmd if step.oMcmd is None else step.oMcmd)

    def _react(self, what: Kind, t: float, oMcmd: pin.SE3) -> None:
        act = action(self.where, what, self.cfg.screw.on_failure)
        if act != Action.KEEP:
            self._enter(_ACTION_PHASES[act], t, oMcmd)

    def _fail(self, result: Result, reason: str) -> bool:
        """Keep the first failure's cause; False when no run is in progress."""
        if self.phase in (Phase.DONE, Phase.IDLE):
            return False
        if self.result == Result.NONE:
            self.result, self.reason = result, reason
        return True

    def _enter(self, phase: Phase, t: float, oMcmd: pin.SE3) -> None:
        phase = route(self, phase)
        if self._pause.since is not None:  # a failure or a stop ends the pause
            self._pause.end(t)
        if self.history and self.history[-1].t_end is None:
            self.history[-1].t_end = t
        self.history.append(PhaseRecord(phase.value, t))
        spec = PHASES[phase]
        self.phase = phase
        self.thread.tool_prev = None  # the rotation is counted from the phase's first cycle
        self.out = PhaseOutput(oMcmd.copy())
        timeout = None if spec.timeout is None else spec.timeout(self.cfg.timeouts)
        clock = t - self._pause.paused_s  # the phases see the phase clock
        self._active = ActivePhase(spec, spec.enter(self, clock, oMcmd), clock, timeout)
