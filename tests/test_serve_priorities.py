"""`pipebolt serve`'s scheduling where real-time is permitted: the controller's loop SCHED_FIFO
50, its link thread 10, the web server's event loop 5; every other thread of both processes
normal (a real-time thread's workers must not inherit its class: pipebolt/pacing.py); the 3D
view's process (server/view_host.py) normal at nice 0 in every thread."""

from __future__ import annotations

import os
import secrets

import pytest
from helpers import Served, children, scratch
from test_controller_process import fifo_permitted

pytestmark = pytest.mark.skipif(not fifo_permitted(), reason="SCHED_FIFO not permitted here")


def policies(pid: int) -> dict[int, tuple[int, int]]:
    out = {}
    for tid in map(int, os.listdir(f"/proc/{pid}/task")):
        try:
            out[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
        except ProcessLookupError:
            continue
    return out


def test_the_stop_path_is_real_time_in_priority_order_and_nothing_else_is():
    served = Served(scratch(), secrets.token_hex(16), timeout=120)
    try:
        web = policies(served.proc.pid)
        assert web.pop(served.proc.pid) == (os.SCHED_FIFO, 5)
        assert len(web) >= 1  # the thread pool's (the audit writer starts with a POST)
        assert all(p == (os.SCHED_OTHER, 0) for p in web.values()), web
        (view_pid,) = children(served.proc.pid, b"server.view_host")
        view = policies(view_pid)
        assert len(view) >= 3  # the channel's, viser's, the viz thread
        assert all(p == (os.SCHED_OTHER, 0) for p in view.values()), view
        assert {os.getpriority(os.PRIO_PROCESS, tid) for tid in view} == {0}
        ctl_pid = served.controller_pid
        ctl = policies(ctl_pid)
        assert ctl.pop(ctl_pid) == (os.SCHED_FIFO, 10)
        fifo = sorted(p for p in ctl.values() if p[0] == os.SCHED_FIFO)
        assert fifo == [(os.SCHED_FIFO, 50)]  # the control loop
    finally:
        served.close()
