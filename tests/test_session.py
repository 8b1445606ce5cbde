"""Session: states and refusals, stop in the next cycle, gains validation and persistence,
a whole run recorded, real-time pacing."""

import json
import time

import helpers
import pytest

from pipebolt.session import Conflict, Rejected, Session, State


def wait_for(pred, timeout=10.0):
    return helpers.wait_for(pred, timeout, every=0.005)


@pytest.fixture
def fast(app, tmp_path):
    """A session running the simulator as fast as the CPU allows."""
    with Session(app, tmp_path, speed=None, priority=False) as s:
        yield s


def test_starts_idle_and_reports_status(fast):
    assert wait_for(lambda: fast.stats.cycles > 10)
    st = fast.status()
    assert st["state"] == "idle" and st["backend"] == "sim" and st["fault"] is None
    assert set(st["loop"]) >= {
        "rate_hz",
        "overruns",
        "overrun_fraction",
        "cycles",
        "max_cycle_us",
        "p99_cycle_us",
    }
    snap = fast.telemetry()
    assert snap["type"] == "telemetry" and len(snap["q"]) == 6 and len(snap["tool_wxyz"]) == 4


def test_conflicts_while_running_then_stop_holds(fast):
    st = fast.start(seed=4)
    assert st["state"] == "calibrating" and st["run_id"] == 1
    for refused in (fast.start, fast.calibrate, fast.reset):
        with pytest.raises(Conflict):
            refused()
    info = fast.wait_stop_applied(fast.stop(), 2.0)
    assert info["applied"] and fast.state == State.STOPPED
    assert wait_for(lambda: fast.store.get_run(1)["state"] == "stopped")
    assert fast.reset()["state"] == "idle"


def test_stop_takes_effect_in_the_next_cycle(app, tmp_path):
    with Session(app, tmp_path, speed=1.0, priority=False) as s:
        s.start(seed=2)
        time.sleep(0.3)
        for _ in range(20):
            before = s.stats.cycles  # completed cycles; the one running now has this index
            info = s.wait_stop_applied(s.stop(), 1.0)
            assert info["applied"] and info["applied_cycle"] - before <= 1
            assert s.state == State.STOPPED, s.status()
            time.sleep(0.003)


def test_fault_refuses_start_until_reset(fast):
    backend = fast.rig.backend
    write = backend.write

    def broken(q):
        raise RuntimeError("drive 3 lost")

    backend.write = broken
    assert wait_for(lambda: fast.state == State.FAULT)
    assert "drive 3 lost" in fast.status()["fault"]["reason"]
    with pytest.raises(Conflict, match="reset first"):
        fast.start()
    backend.write = write
    fast.stop()  # accepted in fault, stays in fault
    assert wait_for(lambda: fast.status()["state"] == "fault")
    assert fast.reset()["state"] == "idle"
    assert fast.start()["state"] == "calibrating"


def test_bad_gains_change_nothing(fast):
    before = fast.get_gains()
    cases = [
        ({"mass": [1.0] * 5}, "mass"),
        ({"damping": [400, 400, 400, 0.5, 0.5, float("nan")]}, "damping"),
        ({"mass": [0.0, 2, 2, 0.01, 0.01, 0.002]}, "mass"),
        ({"damping": [1e6, 400, 400, 0.5, 0.5, 0.1]}, "damping"),  # unstable at dt
        ({"filter_cutoff_hz": 900.0}, "filter_cutoff_hz"),  # above Nyquist
        ({"inertia": [1] * 6}, "inertia"),
    ]
    for changes, field in cases:
        with pytest.raises(Rejected) as exc:
            fast.set_gains(changes)
        assert exc.value.field.startswith(field), (changes, exc.value.field)
    assert fast.get_gains() == before
    assert not fast.gains_file.path.exists()


def test_accepted_gains_apply_and_persist(app, tmp_path):
    with Session(app, tmp_path, speed=None, priority=False) as s:
        out = s.set_gains({"damping": [300, 300, 300, 0.5, 0.5, 0.1]})
        assert out["damping"][0] == 300 and s.get_gains()["damping"][0] == 300
        assert out["mass"] == list(app.controller.gains.mass)  # merged, not replaced
    saved = json.loads((tmp_path / "gains.json").read_text())
    assert saved["damping"][0] == 300
    with Session(app, tmp_path, speed=None, priority=False) as again:
        assert again.get_gains()["damping"][0] == 300
        assert again.app.controller.gains.damping[0] == 300  # the next run's rig uses them


def test_unknown_start_argument_is_rejected(fast):
    with pytest.raises(Rejected) as exc:
        fast.start(speed=3)
    assert exc.value.field == "speed" and fast.state == State.IDLE
    assert fast.store.list_runs() == []


@pytest.mark.slow
def test_full_run_is_recorded(fast):
    fast.start(seed=0)
    assert wait_for(lambda: fast.state == State.RUNNING, 30)
    assert wait_for(lambda: (fast.store.get_run(1) or {}).get("state") == "finished", 60)
    run = fast.store.get_run(1)
    assert run["success"] and run["result"] == "ok", run
    s = run["summary"]
    assert s["seed"] == 0 and s["calibration"]["mass_kg"] > 0 and s["turns"] > 0.7
    csv = fast.store.telemetry_csv(1).decode()
    assert csv.startswith("t,phase,fx") and "screw_in" in csv and "calibrate" in csv
    # the event follows the stored record (clients can fetch the run when they see it)
    assert wait_for(lambda: len(fast.events_since(0)[1]) >= 2, 5)
    _, events = fast.events_since(0)
    assert [e["kind"] for e in events] == ["run_started", "run_finished"]
    assert fast.status()["state"] == "idle" and fast.status()["result"] == "ok"


def test_real_time_pacing(app, tmp_path):
    """1 kHz on absolute deadlines: never faster than real time; on time unless the machine
    is too loaded for a thread without real-time priority."""
    with Session(app, tmp_path, speed=1.0) as s:
        wait_for(lambda: s.stats.cycles > 50)
        c0, t0, r0 = s.stats.cycles, time.perf_counter(), s.rig.cycle.t
        time.sleep(1.0)
        c1, t1, r1 = s.stats.cycles, time.perf_counter(), s.rig.cycle.t
        rate = (c1 - c0) / (t1 - t0)
        assert rate < 1010, rate  # absolute deadlines: no catching up beyond real time
        assert abs((r1 - r0) - (c1 - c0) * s.dt) < 0.01  # one dt of robot time per cycle
        if s.priority.startswith("SCHED_FIFO"):
            assert rate > 950, rate
            assert s.status()["loop"]["overrun_fraction"] < 0.2


def test_running_telemetry_is_checkpointed_to_disk(app, tmp_path):
    """A crash mid-run loses at most CHECKPOINT_S of telemetry: it is appended while running."""
    with Session(app, tmp_path, speed=1.0, priority=False) as s:
        s.start(seed=0)
        partial = s.store.partial_path(1)
        assert wait_for(lambda: partial.exists() and partial.read_text().count("\n") > 50, 10)
        lines = partial.read_text().splitlines()
        assert lines[0].startswith("t,phase,fx") and lines[-1].split(",")[1] == "calibrate"
        s.stop()
        assert wait_for(lambda: (s.store.get_run(1) or {}).get("state") == "stopped", 10)
        assert wait_for(lambda: not partial.exists(), 5)  # the full CSV is in the database now
        assert s.store.telemetry_csv(1).startswith(b"t,phase,fx")
