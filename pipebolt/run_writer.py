"""The writer thread of the controller session: records finished runs, checkpoints the
running one.

A finished run (its `RunOutcome`, captured on the loop thread) is summarised here and stored
in the RunStore with its telemetry CSV, and a `run_finished` event follows the stored record.
Between jobs the thread appends the running run's new telemetry rows to its partial CSV
(RunStore.partial_path), so a crash loses at most CHECKPOINT_S of it.
"""

from __future__ import annotations

import csv
import logging
import os
import queue
import tempfile
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from .demo import RunOutcome, summarize
from .jsonsafe import json_safe
from .runstore import RunStore
from .telemetry import Recorder

log = logging.getLogger("pipebolt.session")

CHECKPOINT_S = 1.0  # telemetry of a running run reaches the disk at least this often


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

    def _loop(self) -> None:
        while True:
            try:
                job = self._jobs.get(timeout=CHECKPOINT_S)
            except queue.Empty:
                self._checkpoint()
                continue
            if job is None:
                return
            try:
                self._write(job)
            except Exception as exc:  # keep the thread: the next run must still be recorded
                log.error("could not record run %s: %s", job.run_id, exc)

    def _checkpoint(self) -> None:
        running = self._running()
        if running is None or running[1] is None:
            return
        run_id, rec = running
        done = self._partial[1] if self._partial[0] == run_id else 0
        try:
            rows, end = rec.rows_from(done)
            if not len(rows) and done:
                return
            path = self.store.partial_path(run_id)
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "a", newline="") as fh:
                w = csv.writer(fh)
                if done == 0:
                    w.writerow(rec.columns)
                w.writerows(rec.csv_rows(rows))
                fh.flush()
                os.fsync(fh.fileno())
            self._partial = (run_id, end)
        except Exception as exc:  # never take the writer thread down
            log.error("telemetry checkpoint failed: %s", exc)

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


def _csv_bytes(recorder: Recorder | None, tmp_dir: Path) -> bytes | None:
    if recorder is None:
        return None
    with tempfile.TemporaryDirectory(dir=tmp_dir) as d:
        path = Path(d) / "telemetry.csv"
        recorder.write_csv(path)
        return path.read_bytes()
