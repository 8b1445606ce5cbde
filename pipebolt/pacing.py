"""Pacing of the controller's loop thread: its statistics, the absolute-deadline wait, and the
request for a real-time scheduling class."""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from typing import Any

import numpy as np


class LoopStats:
    """Pacing figures of the loop thread. Durations in a ring of the last `window` cycles."""

    def __init__(self, period_s: float | None, window: int = 4096):
        self.period_s = period_s
        self.cycles = 0
        self.overruns = 0
        self.durations = np.zeros(window)
        self.rate_hz = 0.0
        self._rate_t0 = time.perf_counter()
        self._rate_n = 0

    def add(self, duration_s: float, late: bool, now: float) -> None:
        self.durations[self.cycles % len(self.durations)] = duration_s
        self.cycles += 1
        self.overruns += late
        self._rate_n += 1
        if now - self._rate_t0 >= 0.5:
            self.rate_hz = self._rate_n / (now - self._rate_t0)
            self._rate_t0, self._rate_n = now, 0

    def as_dict(self) -> dict[str, Any]:
        n = min(self.cycles, len(self.durations))
        d = self.durations[:n] if n else np.zeros(1)
        return {
            "rate_hz": round(self.rate_hz, 1),
            "period_s": self.period_s,
            "cycles": self.cycles,
            "overruns": self.overruns,
            "overrun_fraction": self.overruns / self.cycles if self.cycles else 0.0,
            "max_cycle_us": round(float(d.max()) * 1e6, 1),
            "p99_cycle_us": round(float(np.percentile(d, 99)) * 1e6, 1),
        }


class Deadlines:
    """Absolute release times every period_s [s] (perf_counter time): a late cycle does not
    shift the ones after it, but a cycle more than a period late re-anchors the schedule at
    its end instead of catching up with a burst. period_s None: no pacing (never late)."""

    def __init__(self, period_s: float | None):
        self.period_s = period_s
        self.release = time.perf_counter()

    def advance(self, end: float) -> bool:
        """The cycle released at `release` ended at `end`: move to the next release; returns
        whether the cycle overran its deadline."""
        if self.period_s is None:
            return False
        deadline = self.release + self.period_s
        self.release = deadline if end < deadline + self.period_s else end
        return end > deadline

    def sleep(self) -> None:
        """Until the next release (at once without pacing)."""
        if self.period_s is not None:
            sleep_until(self.release)

    def wait(self, end: float) -> bool:
        """advance(end), then sleep until the next release; returns whether it overran."""
        late = self.advance(end)
        self.sleep()
        return late


def sleep_until(t: float, spin_s: float = 3e-4) -> None:
    """Sleep until spin_s before t (perf_counter time), then spin on perf_counter."""
    remaining = t - time.perf_counter() - spin_s
    if remaining > 0:
        time.sleep(remaining)
    while time.perf_counter() < t:
        pass


LOOP_FIFO = 50  # the control loop thread


def raise_priority(want: bool = True) -> str:
    """Ask for SCHED_FIFO 50 for the calling thread; returns what it runs at, for /status."""
    if not want or not hasattr(os, "sched_setscheduler"):
        return "normal"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(LOOP_FIFO))
        return f"SCHED_FIFO {LOOP_FIFO}"
    except (OSError, PermissionError):
        return "normal (SCHED_FIFO not permitted)"


STOP_PATH_NICE = -10  # the threads a stop passes through: the server's loop, the link reader
STOP_PATH_FIFO = 10  # the controller's link thread: real-time, below the loop (LOOP_FIFO)
SERVER_FIFO = 5  # the web server's event loop: below the controller's link thread


def raise_thread_fifo(priority: int = STOP_PATH_FIFO, fallback_nice: int = STOP_PATH_NICE) -> str:
    """SCHED_FIFO `priority` for the calling thread where permitted, else nice `fallback_nice`;
    returns what it runs at.

    For a thread that blocks on I/O between short pieces of work (an asyncio loop): a CFS thread
    holding the GIL can be preempted by any busy process on the machine while the control loop
    waits for that GIL; a real-time one only by the loop itself (which then waits on the GIL
    and gives the CPU back). Such a thread must never spin or run long computations: threads it
    starts inherit the class, so give them `normal_thread_priority` (a thread pool's
    initializer). The kernel's RT throttling (sched_rt_runtime_us) is the guard if it does.
    """
    if not hasattr(os, "sched_setscheduler"):
        return "normal"
    if not 0 < priority < LOOP_FIFO:
        raise ValueError(f"priority {priority}: must be within 1-{LOOP_FIFO - 1}, below the loop")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}"
    except (OSError, PermissionError):
        return raise_thread_nice(fallback_nice)


def normal_thread_priority(nice: int = STOP_PATH_NICE) -> str:
    """The calling thread back to SCHED_OTHER at nice `nice` (a worker started by a real-time
    thread: its slow work, e.g. building a run's rig, must not run real-time)."""
    if hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return raise_thread_nice(nice)


def raise_thread_nice(nice: int = STOP_PATH_NICE) -> str:
    """Give the calling thread (Linux: nice is per thread) nice value `nice`, so that the CPU
    goes to it before the normal-priority work of a busy machine (a 3D view, a browser, other
    jobs) when it wakes up; threads it starts afterwards inherit it. Returns what it runs at."""
    if not hasattr(os, "setpriority"):
        return "normal"
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
        return f"nice {nice}"
    except (OSError, PermissionError):
        return "normal (nice not permitted)"


def new_threads_normal(nice: int = STOP_PATH_NICE) -> None:
    """Every thread the threading module starts from now on, in any thread, begins with
    `normal_thread_priority(nice)` (through threading.setprofile, which runs in each new
    thread before its run()): a real-time thread's workers must not inherit its class."""

    def first_call(frame: Any, event: str, arg: Any) -> None:
        sys.setprofile(None)  # once per thread
        normal_thread_priority(nice)

    threading.setprofile(first_call)
