"""The run records: one SQLite file (WAL) shared by the controller (writes) and the server (reads).

A row is created when a run starts (state `running`) and completed when it ends (`finished`,
`stopped` or `fault`) with its summary JSON and its telemetry CSV (a BLOB in the same row, so a
record is complete or absent, never half-written). The controller opens the store as its
`owner`: rows a crash left `running` are then marked `interrupted`. The server opens it
read-mostly (no recovery), so it still serves /runs while the controller is down, and never
marks a live run interrupted.

Thread-safe: one connection shared behind a lock (the server's routes run in a thread pool).
"""

from __future__ import annotations

import json
import sqlite3
import threading
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    started_at  TEXT NOT NULL,   -- wall time, ISO 8601 UTC
    finished_at TEXT,            -- NULL while running
    state       TEXT NOT NULL,   -- running | finished | stopped | fault | interrupted
    success     INTEGER,         -- 1/0 once finished, NULL before
    result      TEXT,            -- result code: ok, hole_not_found, stopped, ...
    summary     TEXT,            -- JSON (pipebolt.demo.summarize + run fields)
    telemetry   BLOB             -- CSV, columns of pipebolt.telemetry.Recorder
)
"""
RUN_STATES = ("running", "finished", "stopped", "fault", "interrupted")
_COLUMNS = "id, started_at, finished_at, state, success, result, summary, telemetry IS NOT NULL"


def now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


class RunStore:
    """Runs in `db_path`. owner=True (the controller): recover rows left `running` on open."""

    def __init__(self, db_path: str | Path, *, owner: bool = False):
        self.path = Path(db_path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(
            self.path, timeout=10.0, isolation_level=None, check_same_thread=False
        )
        with self._lock:
            self._db.execute("PRAGMA busy_timeout = 10000")
            self._db.execute("PRAGMA journal_mode = WAL")
            self._db.execute("PRAGMA synchronous = FULL")
            self._db.execute(SCHEMA)
        self.recovered = self._mark_interrupted() if owner else 0

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def __enter__(self) -> RunStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- writes (the controller) -----------------------------------------------------------
    def create_run(self, summary: dict | None = None) -> int:
        """A new row in state `running`; returns its id."""
        with self._lock:
            cur = self._db.execute(
                "INSERT INTO runs (started_at, state, summary) VALUES (?, 'running', ?)",
                (now_iso(), json.dumps(summary or {})),
            )
            return int(cur.lastrowid)

    def finish_run(
        self,
        run_id: int,
        state: str,
        result: str,
        success: bool,
        summary: dict,
        telemetry_csv: bytes | None,
    ) -> None:
        if state not in RUN_STATES[1:]:
            raise ValueError(
                f"state {state!r}: a finished run is one of {', '.join(RUN_STATES[1:])}"
            )
        with self._lock:
            cur = self._db.execute(
                "UPDATE runs SET finished_at = ?, state = ?, success = ?, result = ?, summary = ?,"
                " telemetry = ? WHERE id = ?",
                (
                    now_iso(),
                    state,
                    int(success),
                    result,
                    json.dumps(summary),
                    telemetry_csv,
                    run_id,
                ),
            )
        if cur.rowcount != 1:
            raise KeyError(f"run {run_id} not found")

    def delete_run(self, run_id: int) -> None:
        """Drop a row whose run never began (refused between create_run and the loop)."""
        with self._lock:
            self._db.execute("DELETE FROM runs WHERE id = ? AND state = 'running'", (run_id,))

    def partial_path(self, run_id: int) -> Path:
        """Where the controller appends a running run's telemetry (the crash-safe copy)."""
        return self.path.parent / "partial" / f"run-{run_id}.csv"

    def _mark_interrupted(self) -> int:
        """Rows a crash left running: state interrupted, telemetry from the partial CSV."""
        with self._lock:
            ids = [r[0] for r in self._db.execute("SELECT id FROM runs WHERE state = 'running'")]
            for run_id in ids:
                partial = self.partial_path(run_id)
                csv = partial.read_bytes() if partial.exists() else None
                self._db.execute(
                    "UPDATE runs SET state = 'interrupted', finished_at = ?, success = 0,"
                    " result = COALESCE(result, 'interrupted'),"
                    " telemetry = COALESCE(telemetry, ?) WHERE id = ?",
                    (now_iso(), csv, run_id),
                )
                partial.unlink(missing_ok=True)
            return len(ids)

    # ---- reads (the server, tests) ---------------------------------------------------------
    def list_runs(self, limit: int = 1000, before: int | None = None) -> list[dict[str, Any]]:
        """Runs newest first, at most `limit`, with id < `before`, without their telemetry
        (`has_telemetry` says if there is one)."""
        where, args = ("WHERE id < ? ", (before,)) if before is not None else ("", ())
        with self._lock:
            rows = self._db.execute(
                f"SELECT {_COLUMNS} FROM runs {where}ORDER BY id DESC LIMIT ?", (*args, limit)
            ).fetchall()
        return [_row(r) for r in rows]

    def get_run(self, run_id: int) -> dict[str, Any] | None:
        with self._lock:
            r = self._db.execute(f"SELECT {_COLUMNS} FROM runs WHERE id = ?", (run_id,)).fetchone()
        return None if r is None else _row(r)

    def count_by_result(self) -> list[tuple[str, str, int]]:
        """(result, state, number of runs) of every ended run (not those still `running`):
        what /metrics reports as pipebolt_runs_total. Rows are never deleted once ended, so
        each count only grows."""
        with self._lock:
            rows = self._db.execute(
                "SELECT COALESCE(result, ''), state, COUNT(*) FROM runs"
                " WHERE state != 'running' GROUP BY 1, 2 ORDER BY 1, 2"
            ).fetchall()
        return [(str(r), str(s), int(n)) for r, s, n in rows]

    def telemetry_csv(self, run_id: int) -> bytes | None:
        """The run's telemetry CSV; None if there is no such run or it has no telemetry yet."""
        with self._lock:
            r = self._db.execute("SELECT telemetry FROM runs WHERE id = ?", (run_id,)).fetchone()
        return None if r is None or r[0] is None else bytes(r[0])


def _row(r: tuple) -> dict[str, Any]:
    run_id, started, finished, state, success, result, summary, has_telemetry = r
    return {
        "id": run_id,
        "started_at": started,
        "finished_at": finished,
        "state": state,
        "success": None if success is None else bool(success),
        "result": result,
        "summary": json.loads(summary) if summary else {},
        "has_telemetry": bool(has_telemetry),
    }
