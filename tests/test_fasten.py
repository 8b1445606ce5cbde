"""Fasten mode (issue 11) against the simulator: a random thread start found by turning back
to the click, the bolt run down five turns by re-gripping (the gripper opened, the wrist turned
back with the bolt left in the thread), cross-threading caught after a re-grip; and the
simulator's gripper on its own."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.assembly import Phase, Result
from pipebolt.rig import assemble, give_true_payload, step

pytestmark = pytest.mark.slow

FASTEN = {"screw": {"mode": "fasten", "target_turns": 5.0}}


def _sim(seed: int, **faults) -> dict:
    sim: dict = {"seed": seed, "thread": {"start_phase": "random"}}
    if faults:
        sim["faults"] = faults
    return sim


def test_random_thread_start_five_turns_engaged_by_regripping(make_rig):
    rig = make_rig(sim=_sim(4), controller=FASTEN, record=False)
    give_true_payload(rig)
    sim, sm = rig.backend, rig.cycle.sm
    # watch the re-grips: with the gripper open the bolt stays put while the wrist turns back,
    # and the sensor does not feel the thread
    during: dict[int, list] = {}  # re-grip -> [(bolt angle, wrist angle, |tz|)]

    def watch():
        if sm.phase == Phase.REGRIP and not sim.gripper.closed:
            tz = abs(float(rig.cycle.wrench_tool[5]))
            during.setdefault(sm.fasten.regrips, []).append((sim.theta, sim.joints.q[-1], tz))

    rig.cycle.start_assembly()
    while not sm.finished and sim.t < 400.0:
        step(rig)
        watch()
    assert sm.result == Result.OK, sm.reason
    assert sm.end_reason == "target_turns"
    assert sm.metrics["engaged_turns"] >= 5.0
    assert sm.fasten.regrips >= 4  # the wrist has about 1.05 turns of range
    # it turned back to the click: about a turn minus the thread-start phase
    phase = sim.thread_start_phase
    backspin = math.radians(sm.metrics["thread_start_backspin_deg"])
    assert backspin == pytest.approx(2 * math.pi - phase, abs=0.35)
    truth = sim.truth()
    assert truth["engaged"] and not truth["gripper_closed"]  # left in the thread, let go of
    assert truth["thread_depth_m"] == pytest.approx(5 * 1.75e-3, abs=1e-3)
    assert len(during) == sm.fasten.regrips
    for rows in during.values():
        bolt, wrist, tz = np.array(rows).T
        assert np.ptp(wrist) > 4.0  # the wrist turned back most of its range ...
        assert np.ptp(bolt) < 1e-9  # ... the bolt did not turn with it
        assert tz.max() < 0.02  # and the thread's torque did not reach the sensor
    names = [p["name"] for p in sm.phases()]
    assert names[:6] == ["approach", "contact", "search", "hole_found", "backspin", "regrip"]
    assert names[-3:] == ["release", "retract", "done"]


def test_cross_threading_after_a_regrip_is_detected(make_rig):
    # the thread runs true for 8 rad (past the first re-grip of screw_in), then cross-threads
    sim = _sim(2, cross_thread=True, cross_thread_after_rad=8.0)
    rig = make_rig(sim=sim, controller=FASTEN, record=False)
    give_true_payload(rig)
    assemble(rig)
    sm = rig.cycle.sm
    assert sm.result == Result.CROSS_THREAD and not sm.success
    names = [p["name"] for p in sm.phases()]
    first_screw = names.index("screw_in")
    assert "regrip" in names[first_screw:]  # it was re-gripped before it was caught
    turned = sm.metrics["engaged_turns"] * 2 * math.pi  # when it was caught (then backed out)
    assert 8.0 < turned < 8.0 + 2 * math.pi  # caught within a turn of the damage
    # turned out by re-gripping first (screw.on_failure = "back_out"), then taken away
    assert "back_out" in names and names[-2:] == ["retract", "done"]
    assert not rig.backend.truth()["engaged"]


def test_one_turn_mode_never_moves_the_gripper(make_rig):
    rig = make_rig(sim={"seed": 5}, record=False)
    give_true_payload(rig)
    assemble(rig)
    sm = rig.cycle.sm
    assert sm.result == Result.OK and sm.metrics["turns"] == pytest.approx(1.0, abs=0.02)
    assert "regrips" not in sm.metrics and rig.gripper_sent
    assert Phase.BACKSPIN.value not in [p["name"] for p in sm.phases()]


def test_sim_gripper_takes_its_travel_time_and_reports_its_force(make_rig):
    rig = make_rig(record=False)
    b = rig.backend
    m = b.read()
    assert m.gripper_closed and m.gripper_force_N == b.cfg.gripper.holding_force_N
    q = m.q.copy()
    b.grip(False)
    n_open = round(b.cfg.gripper.open_time_s / b.dt)
    for _ in range(n_open - 2):
        b.write(q)
    assert b.read().gripper_closed
    for _ in range(4):
        b.write(q)
    m = b.read()
    assert not m.gripper_closed and m.gripper_force_N == 0.0
    b.grip(True)
    for _ in range(round(b.cfg.gripper.close_time_s / b.dt) + 2):
        b.write(q)
    assert b.read().gripper_closed
