"""The writer thread of the controller session: records finished runs, checkpoints the
running one.

A finished run (its `RunOutcome`, captured on the loop thread) is summarised here and stored
in the RunStore with its telemetry CSV, and a `run_finished` event follows the stored record;
then the run is written as MCAP (`<data-dir>/mcap/run-<id>.mcap`, docs/mcap.md) by a child
process, unless `[recording] mcap = false` (the thread checkpoints on meanwhile and collects
the outcome within MCAP_POLL_S). Between jobs the thread appends the running run's
new telemetry rows to its partial CSV (RunStore.partial_path), so a crash loses at most
CHECKPOINT_S of it.

When the store cannot be written (disk full, read-only, I/O error) the control loop is not
affected: a checkpoint that fails is undone (the partial file cut back to its last whole row)
and retried from the same row, a finished run that cannot be stored is kept in memory with its
telemetry and retried every CHECKPOINT_S. An MCAP file that cannot be written is not retried
(the record is stored; GET /runs/{id}/run.mcap builds the file from it). `health()` (in
GET /status `storage`) and the events `storage_error` / `storage_recovered` say so; the log
says it once per new error. A run still unstored when the session closes is named in the log
with what is lost.
"""

from __future__ import annotations

import contextlib
import csv
import logging
import os
import queue
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from .demo import RunOutcome, summarize
from .jsonsafe import json_safe
from .recording.files import mcap_path
from .recording.record import run_metadata
from .recording.recorded import Telemetry
from .recording.worker import ChildWrite
from .runstore import RunStore, now_iso
from .telemetry import Recorder

log = logging.getLogger("pipebolt.session")

CHECKPOINT_S = 1.0  # telemetry of a running run reaches the disk at least this often
MCAP_POLL_S = 0.1  # how often the thread looks at MCAP writes under way [s]
MCAP_CHILDREN = 1  # MCAP files written at once (each by a child process)


@dataclass(frozen=True)
class FinishedRun:
    run_id: int
    state: str  # finished | stopped | fault
    result: str
    outcome: RunOutcome
    wall_s: float  # from start() to the end of the run
    calibration: dict | None
    seed: int | None  # None on hardware
    loop: dict  # the loop statistics at the end
    link_events: list[dict] = field(default_factory=list)  # the operator link's (lease.py)


class RunWriter:
    """store: where runs go; tmp_dir: scratch space for the CSV; running: the running run's
    (id, recorder) or None, read between jobs; emit(kind, **fields): the session's events."""

    def __init__(
        self,
        store: RunStore,
        tmp_dir: Path,
        running: Callable[[], tuple[int, Recorder | None] | None],
        emit: Callable[..., None],
    ):
        self.store = store
        self.tmp_dir = tmp_dir
        self._running = running
        self._emit = emit
        self._jobs: queue.Queue[FinishedRun | None] = queue.Queue()
        self._partial = (0, 0)  # (run id, telemetry rows already in its partial CSV)
        self._thread: threading.Thread | None = None
        self._unstored: list[FinishedRun] = []  # finished runs the store refused, oldest first
        self._errors: dict[str, str] = {}  # "checkpoint" | "store" | "mcap" -> its last error
        self.error_since: str | None = None
        self._mcap_due: list[tuple[FinishedRun, dict]] = []  # stored runs to write as MCAP
        self._children: list[tuple[int, ChildWrite]] = []  # MCAP writes under way (run id)

    def open(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="pipebolt-writer", daemon=True)
        self._thread.start()

    def submit(self, job: FinishedRun) -> None:
        self._jobs.put(job)

    def close(self, timeout: float = 10.0) -> None:
        """Write the jobs already submitted, then end the thread."""
        if self._thread is not None and self._thread.is_alive():
            self._jobs.put(None)
            self._thread.join(timeout)
        for job in self._unstored:
            log.error(
                "run %s (%s, %s) was never stored (%s): its summary and its %d telemetry rows "
                "are lost; its record stays 'running' and the next start files it as "
                "interrupted with the partial CSV checkpointed before the error",
                job.run_id, job.state, job.result, self._errors.get("store"),
                0 if job.outcome.recorder is None else len(job.outcome.recorder.array()),
            )  # fmt: skip

    @property
    def error(self) -> str | None:
        """The storage errors now, None when everything is written."""
        return "; ".join(self._errors.values()) or None

    def health(self) -> dict:
        """The store as the writer sees it (GET /status `storage`)."""
        return {
            "ok": self.error is None,
            "error": self.error,
            "since": self.error_since,
            "unstored_runs": [j.run_id for j in self._unstored],
        }

    def _loop(self) -> None:
        due = time.monotonic() + CHECKPOINT_S  # absolute: a slow checkpoint does not delay the next
        while True:
            wait = max(0.0, due - time.monotonic())
            if self._children or self._mcap_due:  # MCAP writes under way: look at them often
                wait = min(wait, MCAP_POLL_S)
            try:
                job = self._jobs.get(timeout=wait)
            except queue.Empty:
                self._reap()
                if time.monotonic() < due:
                    continue
                due = max(due + CHECKPOINT_S, time.monotonic() + 0.1 * CHECKPOINT_S)
                self._retry()
                self._checkpoint()
                continue
            if job is None:
                self._retry()
                self._reap()
                for run_id, _ in self._children:  # not waited for: they finish their files
                    log.info("run %s: its MCAP file is still being written", run_id)
                for job, _ in self._mcap_due:
                    log.info("run %s: no MCAP file written (GET /runs/%s/run.mcap builds it)",
                             job.run_id, job.run_id)  # fmt: skip
                return
            self._unstored.append(job)
            self._retry()

    def _retry(self) -> None:
        """Store the finished runs still waiting, oldest first; stop at the first refusal.
        Then write the MCAP files of the runs just stored."""
        try:
            self._store_waiting()
        finally:
            self._start_mcap()

    def _start_mcap(self) -> None:
        """Start the MCAP writes due, at most MCAP_CHILDREN at once: back-to-back short runs
        (a stop 0.1 s into each) must not fork a process each, all at the same time."""
        while self._mcap_due and len(self._children) < MCAP_CHILDREN:
            self._write_mcap(*self._mcap_due.pop(0))

    def _store_waiting(self) -> None:
        while self._unstored:
            job = self._unstored[0]
            try:
                self._write(job)
            except Exception as exc:  # keep the thread: the next run must still be recorded
                self._failed("store", f"could not record run {job.run_id}: {exc}")
                return
            self._unstored.pop(0)
            if self._errors.get("store"):
                log.warning("run store: run %s recorded after all", job.run_id)
        self._cleared("store")

    def _failed(self, source: str, error: str) -> None:
        if error != self._errors.get(source):
            log.error("run store: %s", error)
        if not self._errors:
            self.error_since = now_iso()
            self._emit("storage_error", error=error)
        self._errors[source] = error

    def _cleared(self, source: str) -> None:
        if self._errors.pop(source, None) is not None and not self._errors:
            log.warning("run store: writable again (errors since %s)", self.error_since)
            self._emit("storage_recovered", since=self.error_since)
            self.error_since = None

    def _checkpoint(self) -> None:
        running = self._running()
        if running is None or running[1] is None:
            self._cleared("checkpoint")  # a finished run's record supersedes its checkpoints
            return
        run_id, rec = running
        done = self._partial[1] if self._partial[0] == run_id else 0
        path = self.store.partial_path(run_id)
        size = None
        try:
            rows, end = rec.rows_from(done)
            if not len(rows) and done:
                return
            path.parent.mkdir(parents=True, exist_ok=True)
            size = path.stat().st_size if done and path.exists() else 0
            with open(path, "a" if done else "w", newline="") as fh:
                w = csv.writer(fh)
                if done == 0:
                    w.writerow(rec.columns)
                w.writerows(rec.csv_rows(rows))
                fh.flush()
                os.fsync(fh.fileno())
            self._partial = (run_id, end)
        except Exception as exc:  # never take the writer thread down; retried from `done`
            if size is not None:
                with contextlib.suppress(OSError):
                    os.truncate(path, size)  # no half-written row left behind
            self._failed("checkpoint", f"telemetry checkpoint of run {run_id} failed: {exc}")
        else:
            self._cleared("checkpoint")

    def _write(self, job: FinishedRun) -> None:
        summary = summarize(job.outcome, job.wall_s, job.calibration)
        summary.update(run_id=job.run_id, state=job.state, seed=job.seed, loop=job.loop)
        summary["result"] = job.result
        summary["success"] = job.state == "finished" and job.result == "ok"
        if job.link_events:  # link_lost, link_restored, resumed (pipebolt/lease.py)
            summary["link_events"] = job.link_events
        csv = _csv_bytes(job.outcome.recorder, self.tmp_dir)
        self.store.finish_run(
            job.run_id, job.state, job.result, summary["success"], json_safe(summary), csv
        )
        self.store.partial_path(job.run_id).unlink(missing_ok=True)
        self._emit(
            "run_finished",
            run_id=job.run_id,
            state=job.state,
            result=job.result,
            success=summary["success"],
        )
        self._mcap_due.append((job, summary))  # once the store's bookkeeping is done

    def _reap(self) -> None:
        """Collect the MCAP writes that are done; report each like the other storage errors."""
        for run_id, child in [c for c in self._children if c[1].poll()]:
            self._children.remove((run_id, child))
            try:
                stats = child.result()
            except Exception as exc:  # the child's error: the run record stays
                self._failed("mcap", f"MCAP of run {run_id} not written: {exc}")
            else:
                log.debug("run %s: %s, %d bytes in %.2f s", run_id, stats.path,
                          stats.size_bytes, stats.write_s)  # fmt: skip
                self._cleared("mcap")
        self._start_mcap()

    def _write_mcap(self, job: FinishedRun, summary: dict) -> None:
        """Start writing the stored run as MCAP in a child process (pipebolt.recording.worker: off
        this process's GIL, which the loop thread needs every cycle); `_reap` collects it. A
        failure is reported (health, log, storage_error), never raised: the record is
        already stored."""
        rec = job.outcome.recorder
        if rec is None or not job.outcome.app.recording.mcap:
            return
        try:
            record = self.store.get_run(job.run_id) or {}
            meta = run_metadata(summary, started_at=record.get("started_at"))
            path = mcap_path(self.store.path.parent, job.run_id)
            tel = Telemetry.from_recorder(rec, job.outcome.sm.oMtask)
            child = ChildWrite(path, tel, job.outcome.app, summary, meta, self.tmp_dir)
        except Exception as exc:  # disk full, read-only, no process: the run record stays
            self._failed("mcap", f"MCAP of run {job.run_id} not written: {exc}")
        else:
            self._children.append((job.run_id, child))


def _csv_bytes(recorder: Recorder | None, tmp_dir: Path) -> bytes | None:
    if recorder is None:
        return None
    with tempfile.TemporaryDirectory(dir=tmp_dir) as d:
        path = Path(d) / "telemetry.csv"
        recorder.write_csv(path)
        return path.read_bytes()
