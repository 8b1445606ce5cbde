"""Absolute deadlines: a late cycle does not shift the schedule; one a period late re-anchors."""

from __future__ import annotations

import os
import threading

import pytest

from pipebolt.pacing import Deadlines, raise_thread_nice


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
