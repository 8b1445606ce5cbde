"""What the controller session shows its link: the newest telemetry snapshot, built on the loop
thread at the telemetry rate (docs/link-protocol.md), and the last events (run started, run
finished, fault), each with a sequence number so a reader asks only for newer ones."""

from __future__ import annotations

import threading
from collections import deque
from typing import Any

from controller.cycle import ControlCycle

from .refusals import Rejected
from .snapshot import telemetry_snapshot


class Publisher:
    """dt: control period [s]; hz: telemetry rate [Hz]."""

    def __init__(self, dt: float, hz: float):
        self.dt = dt
        self.every = 1  # cycles per snapshot
        self.set_rate(hz)
        self.snapshot: dict = {}
        self._snap_seq = 0
        self._events: deque[dict] = deque(maxlen=256)
        self._event_seq = 0
        self._lock = threading.Lock()

    def set_rate(self, hz: float) -> None:
        if not (isinstance(hz, int | float) and 1.0 <= hz <= 1000.0):
            raise Rejected(f"telemetry rate {hz!r} Hz: must be within [1, 1000] Hz", "hz")
        self.every = max(1, round(1.0 / (hz * self.dt)))

    def publish(self, cycle: ControlCycle, **fields: Any) -> None:
        """A new snapshot of `cycle` (fields: telemetry_snapshot's keyword arguments)."""
        self._snap_seq += 1
        self.snapshot = telemetry_snapshot(cycle, seq=self._snap_seq, **fields)

    def emit(self, kind: str, **fields: Any) -> None:
        with self._lock:
            self._event_seq += 1
            self._events.append({"type": "event", "kind": kind, "seq": self._event_seq, **fields})

    def events_since(self, seq: int) -> tuple[int, list[dict]]:
        """Events newer than `seq` and the newest seq (start with 0)."""
        with self._lock:
            return self._event_seq, [e for e in self._events if e["seq"] > seq]
