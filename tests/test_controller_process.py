"""The controller as a real subprocess: answers on an ephemeral link port, exits 0 on SIGTERM
with the open run recorded, and keeps running (and recording) when its client goes away."""

import os
import signal
import subprocess
import sys
import time

import pytest
from helpers import start_controller

from pipebolt.link import request_sync
from pipebolt.runstore import RunStore
from pipebolt.serve_cmd import check_ports


@pytest.fixture
def controller(tmp_path):
    proc, url = start_controller(tmp_path)
    yield proc, url, tmp_path
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def test_status_and_sigterm_exit_0_with_the_run_recorded(controller):
    proc, url, data_dir = controller
    status = request_sync(url, "status")
    assert status["ok"] and status["data"]["state"] == "idle"
    assert request_sync(url, "start", {"seed": 5})["ok"]
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(20) == 0
    with RunStore(data_dir / "runs.sqlite") as store:
        run = store.get_run(1)
    assert run["state"] == "stopped" and run["result"] == "stopped" and run["has_telemetry"]


def test_client_going_away_changes_nothing(controller):
    proc, url, data_dir = controller
    assert request_sync(url, "start", {"seed": 6})["ok"]  # the client disconnects after this
    time.sleep(1.0)
    status = request_sync(url, "status")["data"]  # a new client, later
    assert status["state"] == "calibrating" and status["run_id"] == 1
    assert status["loop"]["cycles"] > 500
    with RunStore(data_dir / "runs.sqlite") as store:
        assert store.get_run(1)["state"] == "running"
    proc.send_signal(signal.SIGINT)
    assert proc.wait(20) == 0


def test_busy_port_is_reported_by_name(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        msg = check_ports("127.0.0.1", {"--api-port": port})
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "pipebolt.cli",
                "serve",
                "--api-port",
                "8000",
                "--viser-port",
                str(port),
                "--data-dir",
                str(tmp_path),
            ],
            capture_output=True,
            text=True,
            timeout=30,
        )
    assert msg == f"port {port} is already in use on 127.0.0.1; choose another with --api-port"
    if "8000 is already in use" not in r.stderr:  # someone may be serving on 8000
        assert r.returncode == 2 and f"port {port} is already in use" in r.stderr
        assert "choose another with --viser-port" in r.stderr


def test_exit_with_parent(tmp_path):
    """Started by `pipebolt serve` (--exit-with-parent): the parent dying stops it cleanly."""
    script = (
        "import subprocess, sys; p = subprocess.Popen([sys.executable, '-m',"
        " 'pipebolt.controller_process', '--data-dir', sys.argv[1], '--exit-with-parent'],"
        " stdout=subprocess.PIPE, text=True); print(p.pid, p.stdout.readline(), flush=True)"
    )
    parent = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path)], capture_output=True, text=True, timeout=60
    )
    pid = int(parent.stdout.split()[0])
    for _ in range(100):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        os.kill(pid, signal.SIGKILL)
        pytest.fail("the controller outlived its parent")


def fifo_permitted() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except PermissionError:
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


@pytest.mark.skipif(not fifo_permitted(), reason="SCHED_FIFO not permitted here")
def test_link_thread_is_real_time_below_the_loop_and_its_workers_are_not(controller):
    """The link thread (the process's main thread) runs SCHED_FIFO 10, the loop 50; the worker
    threads that run the slow commands (start builds a rig) are back to SCHED_OTHER."""
    proc, url, _ = controller
    assert request_sync(url, "start", {"seed": 7})["ok"]  # runs in a worker thread
    time.sleep(0.3)
    policies = {}
    for tid in map(int, os.listdir(f"/proc/{proc.pid}/task")):
        try:
            policies[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
        except ProcessLookupError:
            continue  # a thread that ended meanwhile
    assert policies.pop(proc.pid) == (os.SCHED_FIFO, 10)
    assert request_sync(url, "status")["data"]["priority"] == "SCHED_FIFO 50"
    assert sorted(p for p in policies.values() if p[0] == os.SCHED_FIFO) == [(os.SCHED_FIFO, 50)]
    assert sum(p == (os.SCHED_OTHER, 0) for p in policies.values()) >= 2  # workers, the writer
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(20) == 0
