"""bench/bench_link.py's outage accounting: an outage counts as due to be detected only when
it hit a moving arm (the lease armed from its start to link_timeout_s after it)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

import bench_link

T = bench_link.TIMEOUT_S


def polls(start: float, states: list[tuple[str, str, bool]], every: float = 0.1):
    return [(start + i * every, s, ph, armed) for i, (s, ph, armed) in enumerate(states)]


def test_an_outage_on_a_moving_arm_is_due_and_counted_as_detected_when_caught():
    moving = polls(10.0, [("running", "search", True)] * 11)
    kinds = bench_link.outage_kinds([10.0], [{"detected_monotonic": 10.9}], moving)
    assert kinds[0] | {"states": None} == {
        "start": 10.0, "detected": True, "moving": True, "state": "running", "phase": "search",
        "states": None,
    }  # fmt: skip


def test_an_outage_whose_run_ends_inside_link_timeout_is_not_due():
    ending = [("running", "retract", True)] * 5 + [("stopped", "done", False)] * 6
    kinds = bench_link.outage_kinds([10.0], [], polls(10.0, ending))
    assert kinds[0]["detected"] is False and kinds[0]["moving"] is False
    assert kinds[0]["states"] == ["running/retract", "stopped/done"]


def test_an_undetected_outage_on_a_moving_arm_is_a_miss():
    kinds = bench_link.outage_kinds([10.0], [], polls(10.0, [("running", "search", True)] * 11))
    assert kinds[0]["detected"] is False and kinds[0]["moving"] is True


def test_polls_after_link_timeout_do_not_count():
    late = [*polls(10.0, [("running", "search", True)] * 11), (10.0 + T + 0.5, "idle", None, False)]
    assert bench_link.outage_kinds([10.0], [], late)[0]["moving"] is True
