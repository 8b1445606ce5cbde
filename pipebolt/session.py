"""The controller session: one rig, its control loop on a dedicated real-time thread, the runs.

Threads:
- the **loop thread** runs `step(rig)` every dt on absolute deadlines (pacing.Deadlines).
  Between two steps it drains the command `Mailbox` filled by the other threads (they take
  effect in the next step); `stop()` bypasses the queue and sets the cycle's stop flag
  directly, so it takes effect in the very next step and before any command queued ahead of it.
- the **caller threads** (the link, tests) validate, build the next run's rig and create its
  record (`Runs.prepare`), so the loop thread never does slow work. On the simulator each run
  gets a fresh cell (arm at home, new hole from a new seed); a hardware backend is made once.
- the **writer thread** (`RunWriter`) summarises finished runs and stores them (`RunStore`).

States:
    idle/stopped --start--> calibrating --> running --> idle      (a run: calibrate, assemble)
    idle/stopped --calibrate--> calibrating --> idle
    calibrating/running --link lost, hold--> paused --resume--> calibrating/running
    any but fault --stop--> stopping --> stopped                   (stop wins, paused included)
    fault --reset--> idle
A run is one start(): it calibrates the fresh cell first (as `pipebolt demo` does), then
assembles.

The operator-link watchdog (`operator_link=True`: the controller process of `pipebolt serve`;
pipebolt/lease.py): while a run moves the arm (calibrating, running) the operator's clients
must renew the lease (`renew()`, the link's `renew` message); when nobody has for
`controller.operator_link.link_timeout_s` the loop thread takes `on_link_loss`: hold (pause
the run in its compliant hold, state paused, until `resume()` or stop), retract (end the run
with link_lost through the safe retract) or continue (record only). Each loss is an event
(`link_lost`), in the status (`lease`) and in the run's record (`link_events`). A headless
demo or a Session made without an operator link has no lease.
"""

from __future__ import annotations

import enum
import sys
import threading
import time
from pathlib import Path
from typing import Any

from controller.backend import BackendState
from controller.cycle import Mode
from controller.errors import ConfigError

from .backend_factory import PER_RUN, make_backend, release
from .gains_file import GainsFile
from .lease import DISABLED_VIEW, Lease
from .mailbox import Mailbox
from .pacing import Deadlines, LoopStats, raise_priority
from .publisher import Publisher
from .refusals import Conflict, Rejected
from .rig import CalibrationStart, Rig, build_rig, load_kinematics
from .rig import step as rig_step
from .runs import ActiveRun, Runs
from .runstore import RunStore
from .session_gains import GainsCommands
from .settings import AppConfig
from .snapshot import status_view

GAINS_FILE = "gains.json"
RUNS_DB = "runs.sqlite"


class State(enum.StrEnum):
    IDLE = "idle"
    CALIBRATING = "calibrating"
    RUNNING = "running"
    STOPPING = "stopping"
    STOPPED = "stopped"
    FAULT = "fault"
    PAUSED = "paused"  # the operator link was lost (on_link_loss = "hold"): resume or stop


MOVING = (State.CALIBRATING, State.RUNNING)  # a run moves the arm: the lease is armed


IDLE_STATES = (State.IDLE, State.STOPPED)  # nothing running: a backend fault enters fault


class Session(GainsCommands):
    """Owns a rig and runs it at dt / speed per cycle (speed None: as fast as the CPU allows).

    app: configuration; data_dir: holds gains.json and runs.sqlite; telemetry_hz: rate of the
    telemetry snapshot; calibrate_first: each run identifies the payload first; backend,
    backend_opts: what it drives (backend_factory.make_backend's kind and opts);
    operator_link: an operator's clients reach it over a network (pipebolt serve): watch
    their lease (app.controller.operator_link).
    """

    def __init__(
        self,
        app: AppConfig,
        data_dir: str | Path,
        *,
        speed: float | None = 1.0,
        telemetry_hz: float = 50.0,
        calibrate_first: bool = True,
        priority: bool = True,
        backend: str = "sim",
        backend_opts: dict | None = None,
        operator_link: bool = False,
    ):
        self.data_dir = Path(data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.gains_file = GainsFile(self.data_dir / GAINS_FILE)
        self.app = app
        self.calibrate_first = calibrate_first
        self.want_priority = priority
        self.backend_kind = backend
        kin = load_kinematics(app)
        hw = make_backend(app, backend, kin=kin, **(backend_opts or {}))
        if hw.realtime and speed != 1.0:
            release(hw)
            raise ConfigError(f"the {hw.name} backend runs in real time: speed must be 1")
        self.rig = build_rig(app, record=False, kin=kin, backend=hw)
        self._load_gains()
        self.store = RunStore(self.data_dir / RUNS_DB, owner=True)
        self.dt = app.controller.dt
        self.stats = LoopStats(None if speed is None else self.dt / speed)
        self.priority = "normal"
        self._state = State.IDLE
        self._thread: threading.Thread | None = None
        self.mailbox = Mailbox(self._loop_alive)
        self.publisher = Publisher(self.dt, telemetry_hz)
        self._emit = self.publisher.emit
        self.runs = Runs(self.store, self.data_dir, self._emit)
        self._halted = False  # an exception in the loop: stop stepping until reset
        self._fault: dict | None = None
        self._cal_start: CalibrationStart | None = None
        self._start_lock = threading.Lock()
        self._q = self.rig.backend.read().q.copy()
        self._quit = False
        link = app.controller.operator_link
        self.lease = Lease(link.link_timeout_s, link.on_link_loss) if operator_link else None
        self._resume_state = State.RUNNING  # the state a pause resumes to

    # ---- lifecycle -------------------------------------------------------------------------
    def open(self) -> Session:
        """Start the loop and writer threads."""
        sys.setswitchinterval(2e-4)  # the loop thread must get the GIL back within a period
        self.runs.open()
        self._thread = threading.Thread(target=self._loop, name="pipebolt-loop", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout: float = 10.0) -> None:
        """Stop the arm (hold), finish the open run's record, end the threads, then release a
        hardware backend."""
        if self._loop_alive():
            self.wait_stop_applied(self.stop(), 1.0)
            self._call(lambda: self.runs.finish_open(self.stats.as_dict()), 1.0)
            self._quit = True
            self._thread.join(timeout)
        self.runs.close(timeout)
        if self.backend_kind not in PER_RUN and not self._loop_alive():
            release(self.rig.backend)

    def __enter__(self) -> Session:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- commands (any thread) -------------------------------------------------------------
    @property
    def state(self) -> State:
        return self._state

    def stop(self) -> int:
        """Hold the arm from the next cycle on, in any state. Returns a token for
        `wait_stop_applied`. Never queued: it sets the cycle's flag directly."""
        return self.mailbox.request_stop(self._mark_stopping, lambda: self.rig.cycle.stop())

    def _mark_stopping(self) -> None:
        if self._state != State.FAULT:
            self._state = State.STOPPING  # before the token: the loop then sets stopped

    def wait_stop_applied(self, token: int, timeout: float = 1.0) -> dict:
        """Block until the loop applied stop `token`; returns when and in which cycle."""
        applied, info = self.mailbox.wait_applied(token, timeout)
        return {"state": self._state.value, **info, "applied": applied}

    def start(self, **args: Any) -> dict:
        """Begin a run. args (start_args.StartArgs, simulator only): seed, hole_offset_mm
        [x, y], tilt_deg, fault (cross_thread|jam|no_hole). Raises Conflict or Rejected."""
        if not self._start_lock.acquire(blocking=False):
            raise Conflict("another start is being prepared")
        try:
            self._refuse_start()
            token = self.mailbox.token
            reuse = None if self.backend_kind in PER_RUN else self.rig.backend
            rig, run_id, seed = self.runs.prepare(
                self.app, args, backend=self.backend_kind, reuse=reuse
            )
            try:
                self._call(lambda: self._begin_run(rig, run_id, seed, token))
            except Exception:
                self.store.delete_run(run_id)
                raise
            return self.status()
        finally:
            self._start_lock.release()

    def calibrate(self) -> dict:
        """Identify the payload on the current cell (no run record)."""
        self._call(self._begin_calibration)
        return self.status()

    def reset(self) -> dict:
        """Clear a fault or a stop: back to idle. Conflict while running."""
        self._call(self._reset)
        return self.status()

    def renew(self, who: str = "") -> None:
        """An operator's client is there (any thread; the link's `renew`)."""
        if self.lease is not None:
            self.lease.renew(time.monotonic(), who, self.rig.cycle.t)

    def resume(self) -> dict:
        """Go on with a run paused by a lost operator link, where it stopped. Conflict unless
        paused."""
        self._call(self._resume)
        return self.status()

    def set_telemetry_rate(self, hz: float) -> None:
        self.publisher.set_rate(hz)

    def telemetry(self) -> dict:
        """The latest snapshot (built by the loop thread at the telemetry rate)."""
        return self.publisher.snapshot

    def events_since(self, seq: int) -> tuple[int, list[dict]]:
        """Events newer than `seq` and the newest seq (start with 0)."""
        return self.publisher.events_since(seq)

    def status(self) -> dict:
        view = status_view(
            self.rig.cycle,
            state=self._state.value,
            run_id=self.runs.current_id,
            backend=self.rig.backend.name,
            priority=self.priority,
            stats=self.stats,
            fault=self._fault,
        )
        lease = self.lease
        view["lease"] = DISABLED_VIEW if lease is None else lease.view(time.monotonic())
        view["storage"] = self.runs.writer.health()  # the run store: writable, unstored runs
        bus_stats = getattr(self.rig.backend, "bus_stats", None)  # a fieldbus backend's
        if bus_stats is not None:
            view["bus"] = bus_stats()
        return view

    def _call(self, fn, timeout: float = 2.0) -> Any:
        return self.mailbox.call(fn, timeout)

    def _loop_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # ---- the loop thread -------------------------------------------------------------------
    def _loop(self) -> None:
        self.priority = raise_priority(self.want_priority)
        deadlines = Deadlines(self.stats.period_s)  # None: as fast as possible
        while not self._quit:
            t0 = time.perf_counter()
            try:
                self._cycle()
            except Exception as exc:  # a bug here must not kill the loop: hold and report
                self._halted = True
                self._enter_fault(f"control loop error: {type(exc).__name__}: {exc}")
            end = time.perf_counter()
            self.stats.add(end - t0, deadlines.advance(end), end)
            deadlines.sleep()

    def _cycle(self) -> None:
        mail = self.mailbox
        token = mail.token
        if token != mail.applied:
            self.rig.cycle.stop()  # again: a command drained above may have cleared it
        if not self._halted:
            try:
                m = rig_step(self.rig)
                self._q = m.q
            except Exception as exc:  # the cycle never raises; a backend may
                self._halted = True
                self._enter_fault(f"control loop error: {type(exc).__name__}: {exc}")
            else:
                if not m.ok and self.runs.active is None and self._state in IDLE_STATES:
                    # a backend fault with nothing running: the cycle holds, the state says why
                    self._enter_fault(f"backend fault: {m.fault}")
        if token != mail.applied:
            self._apply_stop(token)
        # a stop that landed inside this step is applied and recorded by the next cycle, and
        # commands wait until then (a stop asked before a command is applied before it)
        if not mail.stop_pending:
            if self._cal_start is not None and self._cal_start.pending():
                pass  # holding still while a hardware sensor bias settles
            elif self.runs.active is not None:
                self._track_run(self.runs.active)
            elif self._state == State.CALIBRATING and self.rig.cycle.mode != Mode.CALIBRATE:
                self._end_calibration()
            if self.lease is not None:
                self._watch_link(self.lease)
            mail.drain()
        if self.stats.cycles % self.publisher.every == 0:
            self._publish_snapshot()

    def _apply_stop(self, token: int) -> None:
        run = self.runs.active
        self._cal_start = None
        if run is not None and run.stage != "tail":
            run.rig.track_peaks = False
            self._finish_run("stopped")
        elif run is not None:
            self._finish_run("finished")
        if self._state != State.FAULT:
            self._state = State.STOPPED
        self.mailbox.stop_applied(token, self.stats.cycles, self.rig.cycle.t)

    def _refuse_start(self) -> None:
        s, what = self._state, "run" if self.runs.active else "calibration"
        if s in (State.RUNNING, State.CALIBRATING, State.PAUSED):
            raise Conflict(f"a {what} is in progress ({s.value})")
        if s == State.FAULT:
            raise Conflict(f"in fault ({(self._fault or {}).get('reason', '')}); reset first")
        if s == State.STOPPING:
            raise Conflict("stopping: wait for the stop to take effect")

    def _begin_run(self, rig: Rig, run_id: int, seed: int | None, token: int) -> None:
        if self.mailbox.token != token:
            raise Conflict("stopped before the run began")
        self._refuse_start()
        if self.runs.active is not None:  # the last run's tail: end it now
            self._finish_run("finished")
        self.rig = rig
        self._halted = False
        run = self.runs.active = ActiveRun(run_id, rig, seed)
        if self.calibrate_first and rig.cycle.calibration_poses is not None:
            self._start_calibration()
        else:
            run.begin_assembly()
            self._state = State.RUNNING
        self._emit("run_started", run_id=run_id, seed=seed)

    def _start_calibration(self) -> None:
        self._cal_start = CalibrationStart(self.rig)  # a hardware sensor bias first, if any
        self._state = State.CALIBRATING

    def _track_run(self, run: ActiveRun) -> None:
        step = run.track()
        if step is None:
            return
        if step.finish is not None:
            self._finish_run(*step.finish)
        if step.fault is not None:
            self._enter_fault(step.fault)
        elif step.state is not None:
            self._state = State(step.state)

    def _finish_run(self, state: str, result: str | None = None) -> None:  # the run in progress
        self.runs.finish(state, result, self.stats.as_dict())

    def _begin_calibration(self) -> None:
        if self._state not in (State.IDLE, State.STOPPED):
            raise Conflict(f"calibrate needs idle or stopped, not {self._state.value}")
        if self.rig.cycle.calibration_poses is None:
            raise Conflict("this robot has no calibration poses (home.toml)")
        if self.runs.active is not None:
            self._finish_run("finished")
        self._start_calibration()

    def _end_calibration(self) -> None:
        cal = self.rig.cycle.calibration
        if cal is None or cal.result is None:
            self._enter_fault(self.rig.cycle.fault or "calibration failed")
        else:
            self._state = State.IDLE

    def _reset(self) -> None:
        if self._state in (State.RUNNING, State.CALIBRATING, State.STOPPING, State.PAUSED):
            raise Conflict(f"cannot reset while {self._state.value}; stop first")
        if self.rig.backend.state == BackendState.FAULT:
            self.rig.backend.activate()
        self.rig.cycle.fault = ""
        self._halted = False
        self._fault = None
        self._state = State.IDLE

    def _enter_fault(self, reason: str) -> None:
        if self._cal_start is not None and self._cal_start.holding and self.runs.active is not None:
            self._finish_run("fault", "calibration_failed")  # it never began
        self._cal_start = None
        self._state = State.FAULT
        self._fault = {"reason": reason, "t": self.rig.cycle.t}
        self._emit("fault", reason=reason, t=self.rig.cycle.t)

    # ---- the operator-link watchdog (loop thread) -------------------------------------------
    def _watch_link(self, lease: Lease) -> None:
        run = self.runs.active
        if self._state == State.PAUSED and not self.rig.cycle.paused:
            self._state = self._resume_state  # a safety abort ended the hold: it retracts
        if run is None or self._state not in MOVING or run.link_lost:
            if lease.armed:
                lease.disarm()
            return
        now = time.monotonic()
        if not lease.armed:
            lease.arm(now, self.rig.cycle.t)  # a full timeout of grace from here
        elif lease.restored():
            self._link_event(run, "link_restored", outage_s=round(now - lease.renewed_at, 4))
        if lease.expired(now):
            self._link_lost(run, lease, now)

    def _link_lost(self, run: ActiveRun, lease: Lease, now: float) -> None:
        cyc = self.rig.cycle
        age = now - lease.renewed_at
        robot_t = lease.renewed_robot_t
        event = self._link_event(
            run,
            "link_lost",
            action=lease.action,
            age_s=round(age, 4),
            robot_age_s=None if robot_t is None else round(cyc.t - robot_t, 4),
            timeout_s=lease.timeout_s,
            state=self._state.value,
            last_renewal_monotonic=lease.renewed_at,
            detected_monotonic=now,
        )
        lease.trip(now, event)
        if lease.action == "hold" and cyc.pause():
            self._resume_state, self._state = self._state, State.PAUSED
        elif lease.action == "retract":
            run.link_lost = True
            cyc.abort_link_lost(
                f"operator link lost: no renewal for {age:.3f} s "
                f"(link_timeout_s = {lease.timeout_s:g} s)"
            )

    def _resume(self) -> None:
        if self._state != State.PAUSED:
            raise Conflict(f"nothing to resume: the session is {self._state.value}, not paused")
        run = self.runs.active
        assert run is not None  # paused is a run's state
        self.rig.cycle.resume()
        self._state = self._resume_state
        pauses = self.rig.cycle.sm.pauses
        paused_s = None
        if pauses and pauses[-1]["t_end"] is not None:
            paused_s = round(pauses[-1]["t_end"] - pauses[-1]["t_start"], 4)
        self._link_event(run, "resumed", paused_s=paused_s)

    def _link_event(self, run: ActiveRun, kind: str, **fields: Any) -> dict:
        """An event of the operator link: in the run's record and to every link client."""
        cyc = self.rig.cycle
        phase = "calibrate" if cyc.mode == Mode.CALIBRATE else cyc.sm.phase.value
        event = {"run_id": run.id, "t": cyc.t, "phase": phase, "time": time.time(), **fields}
        run.link_events.append({"kind": kind, **event})
        self._emit(kind, **event)
        return event

    def _publish_snapshot(self) -> None:
        run, state, q = self.runs.current_id, self._state.value, self._q
        self.publisher.publish(self.rig.cycle, state=state, run_id=run, q=q, stats=self.stats)


__all__ = ["Conflict", "Rejected", "Session", "State"]
