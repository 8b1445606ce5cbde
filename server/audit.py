"""The audit log: every mutating request, refused or not, in the table `audit` of runs.sqlite.

The controller process owns the `runs` table of the same file and writes it through its own
connection; the server writes only `audit`. Both use WAL and a busy timeout, so one waits for
the other's short transaction instead of failing. A request never waits for the disk:
`record()` puts the entry on a queue (microseconds) and a writer thread inserts it, in batches.
When the database cannot be written the entries stay queued (at most MAX_PENDING, oldest
dropped and counted), are logged on stderr one line each so none is lost from sight, the error
is shown in GET /status (`audit`), and the writer retries every RETRY_S.
"""

from __future__ import annotations

import collections
import logging
import queue
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

from pipebolt.runstore import now_iso

log = logging.getLogger("pipebolt.audit")
SCHEMA = """
CREATE TABLE IF NOT EXISTS audit (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    at          TEXT NOT NULL,   -- wall time, ISO 8601 UTC
    who         TEXT NOT NULL,   -- token name, '-' when unauthenticated, 'controller'
    role        TEXT NOT NULL,   -- viewer | operator | engineer | '-'
    client      TEXT NOT NULL,   -- client address
    route       TEXT NOT NULL,   -- 'POST /api/v1/start'
    body_sha256 TEXT NOT NULL,   -- hex digest of the request body as received
    status      INTEGER NOT NULL,-- HTTP status of the answer
    detail      TEXT NOT NULL    -- short: the refusal's reason, or ''
)
"""
COLUMNS = ("id", "at", "who", "role", "client", "route", "body_sha256", "status", "detail")
MAX_PENDING = 10_000
RETRY_S = 1.0
BATCH = 500


class AuditLog:
    def __init__(self, db_path: str | Path) -> None:
        self.path = Path(db_path)
        self._queue: queue.Queue[tuple | None] = queue.Queue()
        self._pending: collections.deque[tuple] = collections.deque()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._idle = threading.Event()
        self._idle.set()
        self.error: str | None = None
        self.dropped = 0
        self.written = 0

    # ---- writing ----------------------------------------------------------------------------
    def record(
        self,
        *,
        who: str,
        role: str,
        client: str,
        route: str,
        body_sha256: str,
        status: int,
        detail: str = "",
    ) -> None:
        """Queue one entry (never blocks, never raises for a database problem)."""
        row = (now_iso(), who, role, client, route, body_sha256, int(status), detail[:300])
        with self._lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="audit", daemon=True)
                self._thread.start()
            self._idle.clear()
        self._queue.put_nowait(row)

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until every queued entry is written (or failed); True if it got there."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self._queue.empty() and self._idle.is_set():
                return True
            time.sleep(0.005)
        return False

    def close(self) -> None:
        with self._lock:
            thread = self._thread
        if thread is not None:
            self._queue.put(None)
            thread.join(5.0)
            with self._lock:
                self._thread = None  # a later record() starts a new writer

    def health(self) -> dict[str, Any]:
        """For GET /status: ok, the last error, entries waiting for the disk, dropped ones."""
        return {
            "ok": self.error is None,
            "error": self.error,
            "pending": len(self._pending) + self._queue.qsize(),
            "dropped": self.dropped,
        }

    def _run(self) -> None:
        db: sqlite3.Connection | None = None
        stopping = False
        while not stopping:
            try:
                item = self._queue.get(timeout=RETRY_S if self._pending else None)
            except queue.Empty:
                item = ()
            batch = [item] if item else []
            stopping = item is None
            while len(batch) < BATCH and not self._queue.empty():
                nxt = self._queue.get_nowait()
                if nxt is None:
                    stopping = True
                    break
                batch.append(nxt)
            self._keep(batch)
            db = self._write(db, batch)
            if self._queue.empty():
                self._idle.set()
        if db is not None:
            db.close()

    def _keep(self, batch: list[tuple]) -> None:
        self._pending.extend(batch)
        while len(self._pending) > MAX_PENDING:
            self._pending.popleft()
            self.dropped += 1

    def _write(self, db: sqlite3.Connection | None, new: list[tuple]) -> sqlite3.Connection | None:
        """Insert every pending entry; on failure log the `new` ones (each entry once)."""
        if not self._pending:
            return db
        rows = list(self._pending)
        try:
            db = db or self._open()
            with db:
                db.executemany(
                    f"INSERT INTO audit ({', '.join(COLUMNS[1:])}) VALUES (?,?,?,?,?,?,?,?)",
                    rows,
                )
        except (sqlite3.Error, OSError) as exc:
            if self.error is None:
                log.error("audit log: cannot write %s: %s (the requests go on)", self.path, exc)
            self.error = f"cannot write {self.path}: {exc}"
            for row in new:
                log.warning("audit (not yet stored): %s", " ".join(map(str, row)))
            if db is not None:
                db.close()
            return None
        if self.error is not None:
            log.info("audit log: writing %s again", self.path)
        self.error = None
        self.written += len(rows)
        for _ in rows:
            self._pending.popleft()
        return db

    def _open(self) -> sqlite3.Connection:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        db = sqlite3.connect(self.path, timeout=10.0, isolation_level=None)
        db.execute("PRAGMA busy_timeout = 10000")
        db.execute("PRAGMA journal_mode = WAL")
        db.execute("PRAGMA synchronous = FULL")
        db.execute(SCHEMA)
        db.isolation_level = ""  # `with db:` is one transaction per batch
        return db

    # ---- reading ----------------------------------------------------------------------------
    def entries(
        self,
        limit: int = 100,
        before: int | None = None,
        who: str | None = None,
        status: int | None = None,
    ) -> list[dict[str, Any]]:
        """Entries newest first: at most `limit`, with id < before, of token `who`, with this
        HTTP status."""
        where, args = [], []
        for clause, value in (("id < ?", before), ("who = ?", who), ("status = ?", status)):
            if value is not None:
                where.append(clause)
                args.append(value)
        sql = f"SELECT {', '.join(COLUMNS)} FROM audit"
        sql += f" WHERE {' AND '.join(where)}" if where else ""
        sql += " ORDER BY id DESC LIMIT ?"
        if not self.path.exists():
            return []
        db = sqlite3.connect(self.path, timeout=10.0)
        try:
            db.execute("PRAGMA busy_timeout = 10000")
            try:
                rows = db.execute(sql, (*args, limit)).fetchall()
            except sqlite3.OperationalError as exc:
                if "no such table" in str(exc):
                    return []
                raise
        finally:
            db.close()
        return [dict(zip(COLUMNS, r, strict=True)) for r in rows]
