"""The assembly state machine against the simulator: the nominal path and every failure code."""

from __future__ import annotations

import pytest
from helpers import NOMINAL_PHASES

from controller.assembly import Phase, Result
from pipebolt.rig import assemble, give_true_payload

pytestmark = pytest.mark.slow


def run(make_rig, sim=None, controller=None):
    rig = make_rig(sim=sim, controller=controller, record=False)
    give_true_payload(rig)
    assemble(rig)
    return rig


def test_nominal_assembly_visits_every_phase_in_order(make_rig):
    rig = run(make_rig, sim={"seed": 5, "uncertainty": {"hole_offset_m": [0.003, -0.002, 0.0]}})
    sm = rig.cycle.sm
    assert sm.result == Result.OK, sm.reason
    assert [p["name"] for p in sm.phases()] == NOMINAL_PHASES
    for a, b in zip(sm.phases(), sm.phases()[1:], strict=False):
        assert a["t_end"] == pytest.approx(b["t_start"])
    assert sm.metrics["turns"] == pytest.approx(1.0, abs=0.02)
    assert sm.end_reason == "target_turns"
    # the located hole is where the simulator put it (task frame ~ nominal hole frame)
    x, y = sm.located_hole_task
    assert abs(abs(x) - 0.003) < 1.5e-3 and abs(abs(y) - 0.002) < 1.5e-3


def test_cross_threading_is_detected_never_success(make_rig):
    rig = run(make_rig, sim={"seed": 6, "faults": {"cross_thread": True}})
    sm = rig.cycle.sm
    assert sm.result == Result.CROSS_THREAD and not sm.success
    names = [p["name"] for p in sm.phases()]
    # backed out of the thread, then retracted: a safe exit
    assert names[-3:] == ["screw_out", "retract", "done"]
    assert not rig.backend.truth()["engaged"]


def test_jam_is_detected(make_rig):
    rig = run(make_rig, sim={"seed": 7, "faults": {"jam": True}})
    assert rig.cycle.sm.result == Result.JAM


def test_no_hole_gives_hole_not_found_and_retracts(make_rig):
    rig = run(make_rig, sim={"seed": 8, "faults": {"no_hole": True}})
    sm = rig.cycle.sm
    assert sm.result == Result.HOLE_NOT_FOUND
    assert [p["name"] for p in sm.phases()][-2:] == ["retract", "done"]
    assert sm.metrics["spiral_radius_m"] > rig.app.controller.search.max_radius_m


def test_plate_closer_than_expected_gives_force_limit_in_approach(make_rig):
    rig = run(make_rig, sim={"seed": 9, "uncertainty": {"hole_offset_m": [0.0, 0.0, 0.015]}})
    sm = rig.cycle.sm
    assert sm.result == Result.FORCE_LIMIT
    assert sm.phases()[0]["name"] == "approach" and "approach" in sm.reason


def test_plate_out_of_reach_gives_timeout_in_contact(make_rig):
    rig = run(make_rig, sim={"seed": 10, "uncertainty": {"hole_offset_m": [0.0, 0.0, -0.05]}})
    sm = rig.cycle.sm
    assert sm.result == Result.TIMEOUT and "contact" in sm.reason


def test_wrist_limit_before_min_turns_gives_joint_limit(make_rig):
    rig = run(
        make_rig, sim={"seed": 11}, controller={"screw": {"target_turns": 3.0, "min_turns": 2.0}}
    )
    sm = rig.cycle.sm
    assert sm.result == Result.JOINT_LIMIT
    assert 0.9 < sm.metrics["turns"] < 1.1  # the wrist stops it just past one turn, as in the paper


def test_wrist_limit_after_min_turns_ends_screwing_like_the_paper(make_rig):
    rig = run(
        make_rig, sim={"seed": 12}, controller={"screw": {"target_turns": 3.0, "min_turns": 0.75}}
    )
    sm = rig.cycle.sm
    assert sm.result == Result.OK and sm.end_reason == "wrist_limit"


def test_stale_sensor_gives_sensor_fault_and_holds(make_rig):
    rig = run(make_rig, sim={"seed": 13, "sensor": {"rate_hz": 20.0}})
    sm = rig.cycle.sm
    assert sm.result == Result.SENSOR_FAULT
    assert rig.cycle.mode.value == "hold"


def test_phase_timeout(make_rig):
    rig = run(make_rig, sim={"seed": 14}, controller={"timeouts": {"screw_in_s": 1.0}})
    assert rig.cycle.sm.result == Result.TIMEOUT
    assert "screw_in" in rig.cycle.sm.reason
    assert rig.cycle.sm.phase == Phase.DONE


@pytest.mark.parametrize("offset", [[0.0, 0.0, 0.0], [0.001, 0.0005, 0.0]])
def test_touch_down_inside_the_countersink_is_still_found(make_rig, offset):
    # no drop below the contact point here: the bolt climbs out, the spiral runs back
    rig = run(make_rig, sim={"seed": 100, "uncertainty": {"hole_offset_m": offset}})
    sm = rig.cycle.sm
    assert sm.result == Result.OK, sm.reason
    x, y = sm.located_hole_task
    assert (x * x + y * y) ** 0.5 < 2.5e-3


STIFF = {"contact": {"plate_stiffness_N_m": 3.0e5, "thread_axial_stiffness_N_m": 3.0e5}}


def test_stiff_plate_is_estimated_on_touch_down_and_assembled(make_rig):
    """15 x the default contact stiffness: the touch-down estimate scales z mass and damping
    (and slows the spiral) so that the force loop holds 5 N instead of bouncing."""
    rig = run(make_rig, sim={"seed": 21, **STIFF})
    sm = rig.cycle.sm
    assert sm.result == Result.OK, sm.reason
    assert sm.metrics["contact_stiffness_N_m"] == pytest.approx(3.0e5, rel=0.1)
    assert rig.peak_force < 20.0


def test_stiff_plate_bounces_without_the_stiffness_schedule(make_rig):
    rig = run(
        make_rig, sim={"seed": 21, **STIFF}, controller={"contact": {"max_stiffness_scale": 1.0}}
    )
    sm = rig.cycle.sm
    assert sm.result == Result.TIMEOUT and "contact" in sm.reason
