"""Where the web server's memory grows: tracemalloc, off by default.

`PIPEBOLT_MEMTRACE=1` (or a number of frames per traceback, default 1) starts tracemalloc when
the server starts; every SIGUSR1 then takes a snapshot (on a thread of its own) and writes the
largest differences to the previous one on stderr, one line each starting with `memtrace`
(bench/bench_load.py --memtrace sends the signals at the start and end of its loaded windows).
Tracing costs memory and CPU (every allocation): a diagnosis tool, never on in production.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import tracemalloc
from typing import TextIO

ENV = "PIPEBOLT_MEMTRACE"
TOP = 15
_IGNORED = (tracemalloc.__file__, "<frozen importlib._bootstrap>", "<unknown>")


def frames_from_env(value: str | None) -> int:
    """Frames per traceback that `PIPEBOLT_MEMTRACE` asks for; 0: off. Raises ValueError for
    anything but empty, 0/1/true/false or a number of frames 1-100."""
    text = (value or "").strip().lower()
    if text in ("", "0", "false", "off", "no"):
        return 0
    if text in ("true", "on", "yes"):
        return 1
    if not text.isdigit() or not 1 <= int(text) <= 100:
        raise ValueError(f"{ENV}={value!r}: use 0 (off), 1 (on) or a number of frames 1-100")
    return int(text)


def differences(old: tracemalloc.Snapshot, new: tracemalloc.Snapshot, top: int = TOP) -> list[str]:
    """The total traced difference and the `top` largest per source line, as text lines."""
    keep = [tracemalloc.Filter(False, f) for f in _IGNORED]
    old, new = old.filter_traces(keep), new.filter_traces(keep)
    stats = new.compare_to(old, "lineno")
    total = sum(s.size_diff for s in stats)
    lines = [f"memtrace total {total / 1024:+.1f} KiB traced ({len(stats)} lines differ)"]
    for s in stats[:top]:
        frame = s.traceback[0]
        lines.append(
            f"memtrace {s.size_diff / 1024:+9.1f} KiB {s.count_diff:+7d} blocks "
            f"{frame.filename}:{frame.lineno}"
        )
    return lines


class MemTrace:
    """Snapshots on demand; `step()` returns the differences to the previous one."""

    def __init__(self, frames: int = 1) -> None:
        if not tracemalloc.is_tracing():
            tracemalloc.start(frames)
        self._lock = threading.Lock()
        self._last = tracemalloc.take_snapshot()

    def step(self, top: int = TOP) -> list[str]:
        with self._lock:  # one at a time, in the order asked
            snap = tracemalloc.take_snapshot()
            lines = differences(self._last, snap, top)
            self._last = snap
        return lines


def install_from_env(out: TextIO = sys.stderr) -> MemTrace | None:
    """Start tracing if `PIPEBOLT_MEMTRACE` asks for it, with SIGUSR1 writing the differences;
    None when off. Call from the main thread (signal handlers)."""
    frames = frames_from_env(os.environ.get(ENV))
    if not frames:
        return None
    trace = MemTrace(frames)

    def write() -> None:
        print("\n".join(trace.step()), file=out, flush=True)

    def on_signal(signum: int, frame: object) -> None:
        # comparing takes seconds of Python: on a thread of its own, not on the event loop
        threading.Thread(target=write, name="memtrace", daemon=True).start()

    signal.signal(signal.SIGUSR1, on_signal)
    print(f"memtrace on ({frames} frames): SIGUSR1 writes the differences", file=out, flush=True)
    return trace
