"""The command mailbox: commands run on the loop's thread, a stop overtakes them, and the
loop reports when it applied a stop."""

from __future__ import annotations

import threading

import pytest

from controller.errors import PipeboltError
from pipebolt.mailbox import Mailbox
from pipebolt.refusals import Conflict


def test_a_call_runs_at_the_next_drain_and_returns_its_result():
    box = Mailbox(lambda: True)
    out = {}
    caller = threading.Thread(target=lambda: out.setdefault("r", box.call(lambda: 41 + 1, 5.0)))
    caller.start()
    while caller.is_alive():
        box.drain()
        caller.join(0.001)
    assert out["r"] == 42


def test_commands_wait_behind_a_pending_stop():
    box = Mailbox(lambda: True)
    order: list[str] = []
    token = box.request_stop(lambda: order.append("mark"), lambda: order.append("flag"))
    assert order == ["mark", "flag"] and token == 1 and box.stop_pending
    caller = threading.Thread(target=lambda: box.call(lambda: order.append("reset"), 5.0))
    caller.start()
    for _ in range(50):  # drains while the stop is pending run nothing
        box.drain()
        caller.join(0.001)
    assert order == ["mark", "flag"]
    box.stop_applied(token, cycle=7, t=0.5)
    applied, info = box.wait_applied(token, 0.0)
    assert applied and info["applied_cycle"] == 7 and info["latency_ms"] >= 0
    while caller.is_alive():
        box.drain()
        caller.join(0.001)
    assert order == ["mark", "flag", "reset"]


def test_errors_come_back_to_the_caller():
    assert not Mailbox(lambda: True).wait_applied(1, 0.0)[0]
    with pytest.raises(Conflict, match="not running"):
        Mailbox(lambda: False).call(lambda: None)
    with pytest.raises(PipeboltError, match="did not answer within"):
        Mailbox(lambda: True).call(lambda: None, timeout=0.01)
