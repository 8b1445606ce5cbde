"""The controller session: one rig, its control loop on a dedicated real-time thread, the runs.

Threads:
- the **loop thread** runs `step(rig)` every dt on absolute deadlines (sleep until shortly
  before, then spin on `perf_counter`). Between two steps it drains a command queue filled
  by the other threads (they take effect in the next step); `stop()` bypasses the queue and
  sets the cycle's stop flag directly, so it takes effect in the very next step and before
  any command queued ahead of it.
- the **caller threads** (the link, tests) validate, build the next run's rig (a fresh
  simulated cell: arm at home, new hole from a new seed) and create its record, so the loop
  thread never does slow work.
- the **writer thread** summarises finished runs and stores them (`RunStore`).

States: idle -> (start) calibrating -> running -> idle; (calibrate) calibrating -> idle;
stop: stopping -> stopped (any state but fault); fault -> (reset) idle. A run is one start():
it calibrates the fresh cell first (as `pipebolt demo` does), then assembles.
"""

from __future__ import annotations

import csv
import enum
import math
import os
import queue
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
from pydantic import ValidationError

from controller.assembly import Result
from controller.config import GainsConfig
from controller.cycle import Mode
from controller.errors import ConfigError, PipeboltError, UnstableGainsError

from .demo import summarize
from .gains_file import GainsFile
from .pacing import LoopStats, raise_priority, sleep_until
from .rig import Rig, build_rig
from .rig import step as rig_step
from .runstore import RunStore
from .settings import AppConfig, with_updates
from .snapshot import telemetry_snapshot

GAINS_FILE = "gains.json"
RUNS_DB = "runs.sqlite"
TAIL_S = 0.2  # recorded after the assembly ends, as the headless demo does
HOLD_RESULTS = (Result.SENSOR_FAULT, Result.TRACKING_ERROR)  # the arm cannot be trusted: fault
START_ARGS = ("seed", "hole_offset_mm", "tilt_deg", "fault")


class State(enum.StrEnum):
    IDLE = "idle"
    CALIBRATING = "calibrating"
    RUNNING = "running"
    STOPPING = "stopping"
    STOPPED = "stopped"
    FAULT = "fault"


class Conflict(PipeboltError):  # noqa: N818 - the HTTP word
    """The command is refused in the current state (HTTP 409). The message says why."""

    status = 409


class Rejected(PipeboltError, ValueError):  # noqa: N818
    """An argument is invalid (HTTP 422): `field` names it, the message the allowed range."""

    status = 422

    def __init__(self, message: str, field: str = ""):
        super().__init__(message)
        self.field = field


class _Run:
    def __init__(self, run_id: int, rig: Rig, seed: int):
        self.id, self.rig, self.seed = run_id, rig, seed
        self.wall0 = time.perf_counter()
        self.stage = "calibrate"  # calibrate -> assemble -> tail
        self.tail_until = math.inf
        self.calibration: dict | None = None
        self.checkpointed = 0  # telemetry rows already appended to the partial CSV


CHECKPOINT_S = 1.0  # telemetry of a running run reaches the disk at least this often


class Session:
    """Owns a rig and runs it at dt / speed per cycle (speed None: as fast as the CPU allows).

    app: configuration; data_dir: holds gains.json and runs.sqlite; telemetry_hz: rate of the
    telemetry snapshot; calibrate_first: each run identifies the payload of its fresh cell.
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
    ):
        self.data_dir = Path(data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.gains_file = GainsFile(self.data_dir / GAINS_FILE)
        self.app = app
        self.speed = speed
        self.calibrate_first = calibrate_first
        self.want_priority = priority
        self.rig = build_rig(app, record=False)
        gains = self.gains_file.load(self.rig.cycle.check_gains)
        if gains is not None:
            self.rig.cycle.set_gains(gains, ramp_s=0.0)
            self._set_app_gains(gains)
        self.store = RunStore(self.data_dir / RUNS_DB, owner=True)
        self.dt = app.controller.dt
        self.stats = LoopStats(None if speed is None else self.dt / speed)
        self.priority = "normal"
        self._state = State.IDLE
        self._commands: queue.SimpleQueue = queue.SimpleQueue()
        self._deferred: tuple | None = None  # a command held back behind a pending stop
        self._writer_jobs: queue.Queue = queue.Queue()
        self._run: _Run | None = None
        self._last_run_id: int | None = None
        self._halted = False  # an exception in the loop: stop stepping until reset
        self._fault: dict | None = None
        self._stop_token = 0
        self._stop_lock = threading.Lock()
        self._stop_requested_at = 0.0
        self._stop_applied = 0
        self._stop_info: dict = {}
        self._stop_cond = threading.Condition()
        self._start_lock = threading.Lock()
        self._events: deque[dict] = deque(maxlen=256)
        self._event_seq = 0
        self._events_lock = threading.Lock()
        self._snapshot: dict = {}
        self._snap_seq = 0
        self.set_telemetry_rate(telemetry_hz)
        self._q = self.rig.backend.read().q.copy()
        self._quit = False
        self._thread: threading.Thread | None = None
        self._writer: threading.Thread | None = None

    # ---- lifecycle -------------------------------------------------------------------------
    def open(self) -> Session:
        """Start the loop and writer threads."""
        sys.setswitchinterval(2e-4)  # the loop thread must get the GIL back within a period
        self._writer = threading.Thread(
            target=self._write_loop, name="pipebolt-writer", daemon=True
        )
        self._writer.start()
        self._thread = threading.Thread(target=self._loop, name="pipebolt-loop", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout: float = 10.0) -> None:
        """Stop the arm (hold), finish the open run's record, end the threads."""
        if self._thread is not None and self._thread.is_alive():
            self.wait_stop_applied(self.stop(), 1.0)
            self._call(self._finish_tail_now, 1.0)
            self._quit = True
            self._thread.join(timeout)
        if self._writer is not None and self._writer.is_alive():
            self._writer_jobs.put(None)
            self._writer.join(timeout)
        self.store.close()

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
        with self._stop_lock:
            self._stop_requested_at = time.monotonic()
            if self._state != State.FAULT:
                self._state = State.STOPPING  # before the token: the loop then sets stopped
            cycle = self.rig.cycle
            self._stop_token += 1  # before the flag: a step that sees the flag sees the token
            cycle.stop()
            return self._stop_token

    def wait_stop_applied(self, token: int, timeout: float = 1.0) -> dict:
        """Block until the loop applied stop `token`; returns when and in which cycle."""
        with self._stop_cond:
            self._stop_cond.wait_for(lambda: self._stop_applied >= token, timeout)
            return {
                "state": self._state.value,
                **self._stop_info,
                "applied": self._stop_applied >= token,
            }

    def start(self, **args: Any) -> dict:
        """Begin a run on a fresh simulated cell. args: seed, hole_offset_mm [x, y],
        tilt_deg, fault (cross_thread|jam|no_hole). Raises Conflict or Rejected."""
        if not self._start_lock.acquire(blocking=False):
            raise Conflict("another start is being prepared")
        try:
            self._refuse_start()
            token = self._stop_token
            run_app, seed = self._run_app(args)
            rig = build_rig(run_app)  # its own Kinematics: nothing shared with the loop thread
            run_id = self.store.create_run({"seed": seed, "args": args})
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

    def get_gains(self) -> dict:
        return self.rig.cycle.cfg.gains.model_dump()

    def set_gains(self, changes: dict, ramp_s: float = 0.5) -> dict:
        """Merge `changes` into the current gains, validate (shape, finite, sign, stability at
        dt), persist and apply atomically with a ramp. Raises Rejected naming the field;
        on error nothing changes."""
        with self._start_lock:  # a run being prepared takes the gains it started with
            gains = self.check_gains(changes)
            previous = self.gains_file.save(gains)
            try:
                self._call(lambda: self._apply_gains(gains, ramp_s))
            except Exception:
                self.gains_file.restore(previous)
                raise
        return gains.model_dump()

    def check_gains(self, changes: dict) -> GainsConfig:
        try:
            gains = self.rig.cycle.cfg.gains.with_changes(changes)
        except ConfigError as exc:
            raise Rejected(str(exc), exc.field) from None
        try:
            self.rig.cycle.check_gains(gains)
        except UnstableGainsError as exc:
            raise Rejected(str(exc), exc.field or "gains") from None
        except ConfigError as exc:
            raise Rejected(str(exc), "filter_cutoff_hz") from None
        return gains

    def set_telemetry_rate(self, hz: float) -> None:
        if not (isinstance(hz, int | float) and 1.0 <= hz <= 1000.0):
            raise Rejected(f"telemetry rate {hz!r} Hz: must be within [1, 1000] Hz", "hz")
        self._snap_every = max(1, round(1.0 / (hz * self.dt)))

    def telemetry(self) -> dict:
        """The latest snapshot (built by the loop thread at the telemetry rate)."""
        return self._snapshot

    def events_since(self, seq: int) -> tuple[int, list[dict]]:
        """Events newer than `seq` and the newest seq (start with 0)."""
        with self._events_lock:
            return self._event_seq, [e for e in self._events if e["seq"] > seq]

    def status(self) -> dict:
        cyc = self.rig.cycle
        calibrating = cyc.mode == Mode.CALIBRATE
        sm = cyc.sm
        return {
            "state": self._state.value,
            "phase": "calibrate" if calibrating else sm.phase.value,
            "result": sm.result.value or None,
            "reason": sm.reason or cyc.fault or None,
            "backend": self.rig.backend.name,
            "run_id": self._run.id if self._run else self._last_run_id,
            "calibration_progress": cyc.calibration.progress if calibrating else None,
            "priority": self.priority,
            "loop": self.stats.as_dict(),
            "fault": self._fault,
        }

    # ---- the loop thread -------------------------------------------------------------------
    def _loop(self) -> None:
        self.priority = raise_priority(self.want_priority)
        period = self.stats.period_s
        release = time.perf_counter()
        while not self._quit:
            t0 = time.perf_counter()
            try:
                self._cycle()
            except Exception as exc:  # a bug here must not kill the loop: hold and report
                self._halted = True
                self._enter_fault(f"control loop error: {type(exc).__name__}: {exc}")
            end = time.perf_counter()
            if period is None:
                self.stats.add(end - t0, False, end)
                continue
            deadline = release + period
            self.stats.add(end - t0, end > deadline, end)
            release = deadline if end < deadline + period else end  # re-anchor when far behind
            sleep_until(release)

    def _cycle(self) -> None:
        token = self._stop_token
        if token != self._stop_applied:
            self.rig.cycle.stop()  # again: a command drained above may have cleared it
        if not self._halted:
            try:
                self._q = rig_step(self.rig).q
            except Exception as exc:  # the cycle never raises; a backend may
                self._halted = True
                self._enter_fault(f"control loop error: {type(exc).__name__}: {exc}")
        if token != self._stop_applied:
            self._apply_stop(token)
        if self._stop_token != self._stop_applied:
            # a stop landed inside this step: the next cycle applies and records it, and
            # commands wait until then (a stop asked before a command is applied before it)
            pass
        else:
            if self._run is not None:
                self._track_run(self._run)
            elif self._state == State.CALIBRATING and self.rig.cycle.mode != Mode.CALIBRATE:
                self._end_calibration()
            self._drain()
        if self.stats.cycles % self._snap_every == 0:
            self._publish_snapshot()

    def _drain(self) -> None:
        """Run queued commands, but none while a stop is pending: a command taken after a stop
        was asked (the token is counted before the caller can queue anything else) waits for
        the next cycle, which applies the stop first."""
        while True:
            if self._deferred is not None:
                item, self._deferred = self._deferred, None
            else:
                try:
                    item = self._commands.get_nowait()
                except queue.Empty:
                    return
            if self._stop_token != self._stop_applied:
                self._deferred = item
                return
            fn, fut = item
            try:
                fut.set_result(fn())
            except Exception as exc:
                fut.set_exception(exc)

    def _call(self, fn: Callable[[], Any], timeout: float = 2.0) -> Any:
        """Run fn on the loop thread at the top of its next cycle; its result or exception."""
        if self._thread is None or not self._thread.is_alive():
            raise Conflict("the control loop is not running")
        fut: Future = Future()
        self._commands.put((fn, fut))
        try:
            return fut.result(timeout)
        except TimeoutError:
            raise PipeboltError(f"the control loop did not answer within {timeout:g} s") from None

    def _apply_stop(self, token: int) -> None:
        cyc = self.rig.cycle
        run = self._run
        if run is not None and run.stage != "tail":
            run.rig.track_peaks = False
            self._finish_run(run, "stopped")
        elif run is not None:
            self._finish_run(run, "finished")
        if self._state != State.FAULT:
            self._state = State.STOPPED
        info = {
            "requested_monotonic": self._stop_requested_at,
            "applied_monotonic": time.monotonic(),
            "applied_cycle": self.stats.cycles,
            "t": cyc.t,
        }
        info["latency_ms"] = 1e3 * (info["applied_monotonic"] - info["requested_monotonic"])
        with self._stop_cond:
            self._stop_info = info
            self._stop_applied = token
            self._stop_cond.notify_all()

    def _refuse_start(self) -> None:
        s = self._state
        if s in (State.RUNNING, State.CALIBRATING):
            raise Conflict(f"a {'run' if self._run else 'calibration'} is in progress ({s.value})")
        if s == State.FAULT:
            raise Conflict(
                f"in fault ({self._fault['reason'] if self._fault else ''}); reset first"
            )
        if s == State.STOPPING:
            raise Conflict("stopping: wait for the stop to take effect")

    def _begin_run(self, rig: Rig, run_id: int, seed: int, token: int) -> None:
        if self._stop_token != token:
            raise Conflict("stopped before the run began")
        self._refuse_start()
        if self._run is not None:  # the last run's tail: end it now
            self._finish_run(self._run, "finished")
        self.rig = rig
        self._halted = False
        run = self._run = _Run(run_id, rig, seed)
        if self.calibrate_first and rig.cycle.calibration_poses is not None:
            rig.cycle.start_calibration()
            self._state = State.CALIBRATING
        else:
            self._begin_assembly(run)
        self._emit("run_started", run_id=run_id, seed=seed)

    def _begin_assembly(self, run: _Run) -> None:
        run.rig.cycle.start_assembly()
        run.rig.track_peaks = True
        run.stage = "assemble"
        self._state = State.RUNNING

    def _track_run(self, run: _Run) -> None:
        cyc = run.rig.cycle
        if run.stage == "calibrate" and cyc.mode != Mode.CALIBRATE:
            cal = cyc.calibration
            if cal is None or cal.result is None:
                self._finish_run(run, "fault", "calibration_failed")
                self._enter_fault(cyc.fault or "calibration failed")
                return
            r = cal.result
            run.calibration = {
                **r.params.to_dict(),
                "residual_rms": {
                    "force_N": r.residual_rms_force_N,
                    "torque_Nm": r.residual_rms_torque_Nm,
                },
            }
            self._begin_assembly(run)
        elif run.stage == "assemble" and cyc.sm.finished:
            run.rig.track_peaks = False
            run.stage, run.tail_until = "tail", cyc.t + TAIL_S
            if cyc.sm.result in HOLD_RESULTS:
                self._finish_run(run, "fault")
                self._enter_fault(cyc.sm.reason or cyc.fault)
            else:
                self._state = State.IDLE
        elif run.stage == "tail" and cyc.t >= run.tail_until:
            self._finish_run(run, "finished")

    def _finish_tail_now(self) -> None:
        if self._run is not None:
            self._finish_run(self._run, "finished" if self._run.stage == "tail" else "stopped")

    def _finish_run(self, run: _Run, state: str, result: str | None = None) -> None:
        """Hand the run to the writer thread: only cheap captures happen here."""
        rig = run.rig
        sm = rig.cycle.sm
        view = SimpleNamespace(
            app=rig.app,
            cycle=SimpleNamespace(sm=sm),
            backend=SimpleNamespace(t=rig.backend.t, truth=_frozen(rig.backend.truth())),
            recorder=rig.recorder,
            peak_force=rig.peak_force,
            peak_torque=rig.peak_torque,
        )
        rig.recorder = None
        job = {
            "run_id": run.id,
            "state": state,
            "result": result or sm.result.value or "stopped",
            "view": view,
            "wall": time.perf_counter() - run.wall0,
            "calibration": run.calibration,
            "seed": run.seed,
            "loop": self.stats.as_dict(),
        }
        self._writer_jobs.put(job)
        self._last_run_id = run.id
        self._run = None

    def _begin_calibration(self) -> None:
        if self._state not in (State.IDLE, State.STOPPED):
            raise Conflict(f"calibrate needs idle or stopped, not {self._state.value}")
        if self.rig.cycle.calibration_poses is None:
            raise Conflict("this robot has no calibration poses (home.toml)")
        if self._run is not None:
            self._finish_run(self._run, "finished")
        self.rig.cycle.start_calibration()
        self._state = State.CALIBRATING

    def _end_calibration(self) -> None:
        cal = self.rig.cycle.calibration
        if cal is None or cal.result is None:
            self._enter_fault(self.rig.cycle.fault or "calibration failed")
        else:
            self._state = State.IDLE

    def _reset(self) -> None:
        if self._state in (State.RUNNING, State.CALIBRATING, State.STOPPING):
            raise Conflict(f"cannot reset while {self._state.value}; stop first")
        backend = self.rig.backend
        if getattr(backend, "state", None) is not None and backend.state.value == "fault":
            backend.activate()
        self.rig.cycle.fault = ""
        self._halted = False
        self._fault = None
        self._state = State.IDLE

    def _enter_fault(self, reason: str) -> None:
        self._state = State.FAULT
        self._fault = {"reason": reason, "t": self.rig.cycle.t}
        self._emit("fault", reason=reason, t=self.rig.cycle.t)

    def _apply_gains(self, gains: GainsConfig, ramp_s: float) -> None:
        self.rig.cycle.set_gains(gains, ramp_s)
        self._set_app_gains(gains)

    def _publish_snapshot(self) -> None:
        self._snap_seq += 1
        self._snapshot = telemetry_snapshot(
            self.rig.cycle,
            seq=self._snap_seq,
            state=self._state.value,
            run_id=self._run.id if self._run else self._last_run_id,
            q=self._q,
            stats=self.stats,
        )

    def _emit(self, kind: str, **fields: Any) -> None:
        with self._events_lock:
            self._event_seq += 1
            self._events.append({"type": "event", "kind": kind, "seq": self._event_seq, **fields})

    # ---- the writer thread -----------------------------------------------------------------
    def _write_loop(self) -> None:
        """Records finished runs; between jobs, appends the running run's new telemetry rows to
        its partial CSV (RunStore.partial_path), so a crash loses at most CHECKPOINT_S of it."""
        while True:
            try:
                job = self._writer_jobs.get(timeout=CHECKPOINT_S)
            except queue.Empty:
                self._checkpoint(self._run)
                continue
            if job is None:
                return
            try:
                self._write_run(job)
            except Exception as exc:  # keep the thread: the next run must still be recorded
                print(
                    f"pipebolt session: could not record run {job['run_id']}: {exc}",
                    file=sys.stderr,
                )

    def _checkpoint(self, run: _Run | None) -> None:
        rec = run.rig.recorder if run is not None else None
        if rec is None:
            return
        try:
            rows, end = rec.rows_from(run.checkpointed)
            if not len(rows) and run.checkpointed:
                return
            path = self.store.partial_path(run.id)
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "a", newline="") as fh:
                w = csv.writer(fh)
                if run.checkpointed == 0:
                    w.writerow(rec.columns)
                w.writerows(rec.csv_rows(rows))
                fh.flush()
                os.fsync(fh.fileno())
            run.checkpointed = end
        except Exception as exc:  # never take the writer thread down
            print(f"pipebolt session: telemetry checkpoint failed: {exc}", file=sys.stderr)

    def _write_run(self, job: dict) -> None:
        view = job["view"]
        summary = summarize(view, job["wall"], job["calibration"])
        summary.update(run_id=job["run_id"], state=job["state"], seed=job["seed"], loop=job["loop"])
        summary["result"] = job["result"]
        summary["success"] = job["state"] == "finished" and job["result"] == "ok"
        csv = _csv_bytes(view.recorder, self.data_dir)
        self.store.finish_run(
            job["run_id"], job["state"], job["result"], summary["success"], _json_safe(summary), csv
        )
        self.store.partial_path(job["run_id"]).unlink(missing_ok=True)
        self._emit(
            "run_finished",
            run_id=job["run_id"],
            state=job["state"],
            result=job["result"],
            success=summary["success"],
        )

    # ---- configuration ---------------------------------------------------------------------
    def _run_app(self, args: dict) -> tuple[AppConfig, int]:
        for key in args:
            if key not in START_ARGS:
                raise Rejected(
                    f"unknown start argument {key!r}; allowed: {', '.join(START_ARGS)}", key
                )
        seed = args.get("seed")
        if seed is None:
            seed = self.app.sim.seed + (self._last_run_id or 0) + 1
        upd: dict = {"seed": seed}
        try:
            if args.get("hole_offset_mm") is not None:
                x, y = (float(v) for v in args["hole_offset_mm"])
                upd["uncertainty"] = {"hole_offset_m": [x / 1e3, y / 1e3, 0.0]}
            if args.get("tilt_deg") is not None:
                upd.setdefault("uncertainty", {})["tilt_deg"] = args["tilt_deg"]
            if args.get("fault"):
                if args["fault"] not in ("cross_thread", "jam", "no_hole"):
                    raise Rejected("fault must be one of cross_thread, jam, no_hole", "fault")
                upd["faults"] = {args["fault"]: True}
            sim = with_updates(self.app.sim, upd)
        except (ValidationError, ValueError, TypeError) as exc:
            raise Rejected(f"invalid start arguments: {exc}", "args") from None
        return self.app.model_copy(update={"sim": sim}), int(seed)

    def _set_app_gains(self, gains: GainsConfig) -> None:
        ctl = self.app.controller.model_copy(update={"gains": gains})
        self.app = self.app.model_copy(update={"controller": ctl})


def _frozen(truth: dict) -> Callable[[], dict]:
    return lambda: truth


def _csv_bytes(recorder, tmp_dir: Path) -> bytes | None:
    if recorder is None:
        return None
    with tempfile.TemporaryDirectory(dir=tmp_dir) as d:
        path = Path(d) / "telemetry.csv"
        recorder.write_csv(path)
        return path.read_bytes()


def _json_safe(x: Any) -> Any:
    """JSON has no NaN or inf: write them as null."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, np.generic):
        return _json_safe(x.item())
    return x


__all__ = ["Conflict", "Rejected", "Session", "State"]
