"""Absolute deadlines: a late cycle does not shift the schedule; one a period late re-anchors."""

from __future__ import annotations

import pytest

from pipebolt.pacing import Deadlines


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
