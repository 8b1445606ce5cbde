"""The operator-link watchdog in a Session on the simulator: a run with no renewals trips no
earlier than link_timeout_s after the last one, and soon after it, and takes the configured
action (hold, retract, continue); resume goes on where the hold began; stop wins over the hold.

The timeout is the default 1 s, so a renewing thread starved by a loaded machine does not trip
it early. The issue's bound (detected within link_timeout_s + 100 ms) is a wall-clock target:
bench/bench_link.py measures it; here the upper bound only has to catch a watchdog that is
late by design (SLACK_S)."""

from __future__ import annotations

import threading
import time

import helpers
import pytest

from pipebolt.session import Conflict, Session, State
from pipebolt.settings import with_updates

TIMEOUT_S = 1.0  # the default
SLACK_S = 0.5  # a late watchdog, not a slow machine (the 100 ms target: bench/bench_link.py)
TARGET_S = TIMEOUT_S + SLACK_S
SPEED = 5.0  # robot time per wall time: the trip (~5.3 s robot) lands in the 16 s search


def wait_for(pred, timeout=30.0, every=0.002):
    return helpers.wait_for(pred, timeout, every)


def session(app, tmp_path, action: str, speed: float | None = SPEED) -> Session:
    link = {"link_timeout_s": TIMEOUT_S, "on_link_loss": action}
    cfg = app.model_copy(
        update={"controller": with_updates(app.controller, {"operator_link": link})}
    )
    return Session(cfg, tmp_path, speed=speed, priority=False, operator_link=True)


class Operator:
    """Renews the lease every 50 ms from its own thread while `renewing` (like the server)."""

    def __init__(self, s: Session):
        self.s, self.renewing, self.last = s, True, 0.0
        self._quit = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._quit:
            if self.renewing:
                self.s.renew("operator")
                self.last = time.monotonic()
            time.sleep(0.05)

    def silent(self) -> float:
        """Stop renewing; returns the time of the last renewal (CLOCK_MONOTONIC)."""
        self.renewing = False
        time.sleep(0.06)
        return self.last

    def close(self):
        self._quit = True
        self._thread.join(1.0)


def run_record(s: Session, run_id: int) -> dict:
    assert wait_for(lambda: s.store.get_run(run_id)["state"] != "running")
    return s.store.get_run(run_id)


def to_phase(s: Session, phase: str) -> None:
    assert wait_for(lambda: s.status()["phase"] == phase, every=0.0005), s.status()


def lost_event(record: dict) -> dict:
    (event,) = [e for e in record["summary"]["link_events"] if e["kind"] == "link_lost"]
    return event


def test_hold_pauses_the_search_and_resume_finishes_the_run(app, tmp_path):
    with session(app, tmp_path, "hold") as s:
        op = Operator(s)
        s.renew("start")
        run_id = s.start(seed=1, hole_offset_mm=[7, 0])["run_id"]
        to_phase(s, "search")
        last = op.silent()
        assert wait_for(lambda: s.state == State.PAUSED, timeout=5.0), s.status()
        st = s.status()
        loss = st["lease"]["last_loss"]
        assert loss["action"] == "hold" and loss["phase"] == "search"
        detection = loss["detected_monotonic"] - last
        assert TIMEOUT_S - 0.005 < detection <= TARGET_S, detection
        assert TIMEOUT_S <= loss["age_s"] <= TARGET_S  # age_s is rounded to 1 ms
        # paused: robot time goes on, the phase and the spiral do not
        sm = s.rig.cycle.sm
        t0, radius0 = s.rig.cycle.t, sm.metrics["spiral_radius_m"]
        time.sleep(0.3)
        assert wait_for(lambda: s.rig.cycle.t > t0 + 0.3)  # (a loaded box runs slower)
        assert s.state == State.PAUSED
        assert sm.phase.value == "search" and sm.metrics["spiral_radius_m"] == radius0
        with pytest.raises(Conflict):
            s.start()
        op.renewing = True
        assert s.resume()["state"] == "running"
        with pytest.raises(Conflict, match="nothing to resume"):
            s.resume()
        record = run_record(s, run_id)
        op.close()
    assert record["state"] == "finished" and record["result"] == "ok", record["summary"]
    kinds = [e["kind"] for e in record["summary"]["link_events"]]
    assert kinds == ["link_lost", "resumed"]
    assert record["summary"]["link_events"][1]["paused_s"] >= 0.3


def test_hold_during_the_calibration_and_resume(app, tmp_path):
    with session(app, tmp_path, "hold", speed=2.0) as s:
        s.renew("start")
        run_id = s.start(seed=2)["run_id"]  # nobody renews after the start (~26 s robot)
        assert wait_for(lambda: s.state == State.PAUSED, timeout=5.0)
        assert s.status()["phase"] == "calibrate"
        progress = s.status()["calibration_progress"]
        time.sleep(0.2)
        assert s.status()["calibration_progress"] == progress  # its clock stands still
        info = s.wait_stop_applied(s.stop(), 1.0)  # stop wins over the hold
        assert info["applied"] and s.state == State.STOPPED
        record = run_record(s, run_id)
    assert record["state"] == "stopped"
    assert lost_event(record)["phase"] == "calibrate"


def test_retract_ends_the_run_with_link_lost_through_the_safe_retract(app, tmp_path):
    with session(app, tmp_path, "retract") as s:
        op = Operator(s)
        s.renew("start")
        run_id = s.start(seed=3, hole_offset_mm=[7, 0])["run_id"]  # a long search
        to_phase(s, "search")
        last = op.silent()
        record = run_record(s, run_id)
        op.close()
    assert record["result"] == "link_lost" and not record["success"]
    names = [p["name"] for p in record["summary"]["phases"]]
    assert names[-3:] == ["search", "retract", "done"]
    event = lost_event(record)
    assert event["action"] == "retract"
    assert TIMEOUT_S - 0.005 < event["detected_monotonic"] - last <= TARGET_S


def test_retract_when_threaded_backs_out_first(app, tmp_path):
    with session(app, tmp_path, "retract", speed=2.0) as s:  # ~2 s robot into a 7 s screw_in
        op = Operator(s)
        s.renew("start")
        run_id = s.start(seed=0)["run_id"]
        to_phase(s, "screw_in")
        op.silent()
        record = run_record(s, run_id)
        op.close()
    assert record["result"] == "link_lost"
    names = [p["name"] for p in record["summary"]["phases"]]
    assert names[-4:] == ["screw_in", "screw_out", "retract", "done"]


def test_continue_only_records_the_loss_and_the_restoration(app, tmp_path):
    with session(app, tmp_path, "continue") as s:
        op = Operator(s)
        s.renew("start")
        run_id = s.start(seed=4)["run_id"]
        to_phase(s, "contact")
        last = op.silent()
        assert wait_for(lambda: s.status()["lease"]["tripped"], timeout=5.0)
        assert s.state == State.RUNNING  # it goes on
        op.renewing = True
        record = run_record(s, run_id)
        op.close()
    assert record["state"] == "finished" and record["result"] == "ok"
    events = record["summary"]["link_events"]
    assert [e["kind"] for e in events] == ["link_lost", "link_restored"]
    assert TIMEOUT_S - 0.005 < events[0]["detected_monotonic"] - last <= TARGET_S


def test_real_time_detection_in_robot_time(app, tmp_path):
    """At speed 1 robot time follows wall time: it never runs ahead of it (a loaded machine's
    missed cycles only let it fall behind)."""
    with session(app, tmp_path, "hold", speed=1.0) as s:
        s.renew("start")
        s.start(seed=1)
        assert wait_for(lambda: s.state == State.PAUSED, timeout=5.0)
        loss = s.status()["lease"]["last_loss"]
        s.wait_stop_applied(s.stop(), 1.0)
    assert TIMEOUT_S <= loss["age_s"] <= TARGET_S  # age_s is rounded to 1 ms
    assert 0.5 * TIMEOUT_S < loss["robot_age_s"] <= loss["age_s"] + 0.01


def test_without_an_operator_link_there_is_no_lease(app, tmp_path):
    with Session(app, tmp_path, speed=None, priority=False) as s:
        assert s.status()["lease"] == {"enabled": False}
        s.renew("nobody listens")
        assert s.lease is None
