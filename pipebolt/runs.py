"""The controller session's runs: the one in progress, the last one's id, their records.

A run is prepared on the caller's thread (`Runs.prepare`: start arguments validated, its rig
built, its record created), then lives on the loop thread as an `ActiveRun` going through its
stages (calibrate -> assemble -> tail). `ActiveRun.track()` is asked once per cycle and says
what the session must do when a stage ends; `Runs.finish` hands the run's record to the
writer thread (RunWriter) with only cheap captures (the summary is made there).
"""

from __future__ import annotations

import math
import sqlite3
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from controller.assembly import Result
from controller.backend import Backend
from controller.cycle import Mode

from .demo import calibration_summary, capture
from .refusals import Conflict
from .rig import Rig, build_rig
from .run_writer import FinishedRun, RunWriter
from .runstore import RunStore
from .settings import AppConfig
from .start_args import parse_start_args, run_config
from .telemetry import Recorder

TAIL_S = 0.2  # recorded after the assembly ends, as the headless demo does
# the arm or its sensor cannot be trusted: the run holds and the session enters fault
HOLD_RESULTS = (
    Result.SENSOR_FAULT,
    Result.TRACKING_ERROR,
    Result.LOOP_STALL,
    Result.DRIVE_FAULT,
    Result.BUS_FAULT,
    Result.GRIPPER_FAULT,
)


class Transition(NamedTuple):
    """finish: record the run as (state, result or None: the state machine's); then fault:
    enter fault with this reason, or else state: the session's new state."""

    finish: tuple[str, str | None] | None = None
    fault: str | None = None
    state: str | None = None


class ActiveRun:
    def __init__(self, run_id: int, rig: Rig, seed: int | None):
        self.id, self.rig, self.seed = run_id, rig, seed
        self.wall0 = time.perf_counter()
        self.stage = "calibrate"
        self.tail_until = math.inf
        self.calibration: dict | None = None
        self.link_events: list[dict] = []  # the operator link's events (session._link_event)
        self.link_lost = False  # ended by a lost link (on_link_loss = "retract")

    def begin_assembly(self) -> None:
        self.rig.cycle.start_assembly()
        self.stage = "assemble"  # peaks from the second cycle on (see rig.assemble)

    def track(self) -> Transition | None:
        cyc = self.rig.cycle
        if self.stage == "calibrate" and cyc.mode != Mode.CALIBRATE:
            cal = cyc.calibration
            if self.link_lost:  # ended in free space, holding: not a calibration failure
                self.calibration = {"error": cyc.fault}
                return Transition(finish=("finished", "link_lost"), state="idle")
            if cal is None or cal.result is None:
                failed = cyc.fault or "calibration failed"
                self.calibration = {"error": failed}  # the record names the cause, as the demo's
                return Transition(finish=("fault", "calibration_failed"), fault=failed)
            self.calibration = calibration_summary(cal.result)
            self.begin_assembly()
            return Transition(state="running")
        if self.stage == "assemble" and not self.rig.track_peaks:
            self.rig.track_peaks = True
        if self.stage == "assemble" and cyc.sm.finished:
            self.rig.track_peaks = False
            self.stage, self.tail_until = "tail", cyc.t + TAIL_S
            if cyc.sm.result in HOLD_RESULTS:
                return Transition(finish=("fault", None), fault=cyc.sm.reason or cyc.fault)
            return Transition(state="idle")
        if self.stage == "tail" and cyc.t >= self.tail_until:
            return Transition(finish=("finished", None))
        return None

    def finished(self, state: str, result: str | None, loop: dict) -> FinishedRun:
        """The run's record for the writer; the rig records no more telemetry."""
        outcome = capture(self.rig)
        self.rig.recorder = None
        return FinishedRun(
            run_id=self.id,
            state=state,
            result=result or outcome.sm.result.value or "stopped",
            outcome=outcome,
            wall_s=time.perf_counter() - self.wall0,
            calibration=self.calibration,
            seed=self.seed,
            loop=loop,
            link_events=self.link_events,
        )


class Runs:
    """store: the run records; data_dir: the writer's scratch space; emit: the session's
    events (run_finished)."""

    def __init__(self, store: RunStore, data_dir: Path, emit: Callable[..., None]):
        self.store = store
        self.active: ActiveRun | None = None  # read and written by the loop thread
        self.last_id: int | None = None
        self.writer = RunWriter(store, data_dir, self._running, emit)

    def open(self) -> None:
        self.writer.open()

    def close(self, timeout: float) -> None:
        """Record the runs already finished, then close the store."""
        self.writer.close(timeout)
        self.store.close()

    @property
    def current_id(self) -> int | None:
        """The run in progress, else the last one."""
        return self.active.id if self.active else self.last_id

    def prepare(
        self, app: AppConfig, args: dict, *, backend: str, reuse: Backend | None
    ) -> tuple[Rig, int, int | None]:
        """Caller thread: the next run's rig (its own Kinematics: nothing shared with the loop
        thread but a hardware backend `reuse`), record id and seed. Raises Rejected."""
        next_seed = app.sim.seed + (self.last_id or 0) + 1
        run_app, seed = run_config(
            app, parse_start_args(args), backend=backend, next_seed=next_seed
        )
        rig = build_rig(run_app, backend=reuse)
        try:
            run_id = self.store.create_run({"seed": seed, "args": args})
        except sqlite3.Error as exc:
            raise Conflict(
                f"the run store cannot be written ({exc}): no run starts without its record"
            ) from None
        return rig, run_id, seed

    def finish(self, state: str, result: str | None, loop: dict) -> None:
        """Loop thread: the run in progress ends; the writer thread records it."""
        run = self.active
        assert run is not None
        self.writer.submit(run.finished(state, result, loop))
        self.last_id = run.id
        self.active = None

    def finish_open(self, loop: dict) -> None:
        """End the run in progress if there is one: finished if only its tail was left."""
        if self.active is not None:
            self.finish("finished" if self.active.stage == "tail" else "stopped", None, loop)

    def _running(self) -> tuple[int, Recorder | None] | None:
        """(id, recorder) of the run in progress, for the writer's checkpoints (its thread)."""
        run = self.active
        return None if run is None else (run.id, run.rig.recorder)
