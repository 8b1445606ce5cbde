"""Absolute deadlines: a late cycle does not shift the schedule; one a period late re-anchors."""

from __future__ import annotations

import os
import threading

import pytest

from pipebolt.pacing import (
    Deadlines,
    new_threads_normal,
    normal_thread_priority,
    raise_thread_fifo,
    raise_thread_nice,
)


def test_deadlines_keep_the_schedule_and_re_anchor_when_far_behind():
    d = Deadlines(0.001)
    d.release = 10.0
    assert d.advance(10.0004) is False and d.release == pytest.approx(10.001)
    assert d.advance(10.0025) is True and d.release == pytest.approx(10.002)  # late, kept
    assert d.advance(10.0100) is True and d.release == 10.0100  # > a period late: re-anchor


def test_no_period_means_no_pacing():
    d = Deadlines(None)
    assert d.advance(1e9) is False
    d.sleep()  # returns at once


def test_raise_thread_nice_is_per_thread() -> None:
    """The calling thread gets the nice value (or says it may not); the process keeps its own."""
    before = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    seen: dict = {}

    def worker() -> None:
        seen["said"] = raise_thread_nice(before + 1)  # a higher value is always permitted
        seen["nice"] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen == {"said": f"nice {before + 1}", "nice": before + 1}
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == before


def _in_thread(fn):
    seen: dict = {}

    def worker() -> None:
        seen["said"] = fn()
        tid = threading.get_native_id()
        seen["policy"] = os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority
        seen["nice"] = os.getpriority(os.PRIO_PROCESS, tid)

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    return seen


def test_raise_thread_fifo_is_per_thread_or_falls_back_to_nice() -> None:
    seen = _in_thread(lambda: raise_thread_fifo(12, fallback_nice=5))
    if seen["said"] == "SCHED_FIFO 12":
        assert seen["policy"] == (os.SCHED_FIFO, 12)
    else:  # not permitted: the nice value instead
        assert seen["said"] == "nice 5" and seen["policy"][0] == os.SCHED_OTHER
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the calling thread keeps its own


def test_raise_thread_fifo_stays_below_the_loop() -> None:
    for bad in (0, 50, 99):
        with pytest.raises(ValueError, match="below the loop"):
            raise_thread_fifo(bad)


def test_a_thread_started_by_a_real_time_one_goes_back_to_normal() -> None:
    def chain():
        raise_thread_fifo(12, fallback_nice=5)
        return _in_thread(lambda: normal_thread_priority(7))

    seen = _in_thread(chain)["said"]
    assert seen["said"] == "nice 7"
    assert seen["policy"] == (os.SCHED_OTHER, 0) and seen["nice"] == 7


def test_new_threads_normal_undoes_what_their_creator_inherits() -> None:
    def chain():
        raise_thread_fifo(12, fallback_nice=5)
        return _in_thread(lambda: "started")

    new_threads_normal(8)
    try:
        seen = _in_thread(chain)["said"]
    finally:
        threading.setprofile(None)
    assert seen["policy"] == (os.SCHED_OTHER, 0) and seen["nice"] == 8
