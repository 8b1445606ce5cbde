"""Fasten mode's failures in the simulator (docs/fastening.md): cross-threading and a jam injected
at the first turn and after one or two re-grips, each detected, backed out by re-gripping and
taken away with the arm; with screw.on_failure = "release", left in the hole with the gripper
open before the arm moves; a gripper too weak for the thread, slipping (the tool turns, the bolt
does not), told apart from a jam. Every retract is checked for the gripper's state and the
thread's hold on the bolt at its start, and the run for its peak forces."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from backends.sim.plant import SLIP, _gripper_slip, initial_state
from controller.assembly import Phase, Result
from pipebolt.rig import give_true_payload, step

TWO_PI = 2 * math.pi
PEAK_N = 15.0  # the peak contact force target; the caps are 40 N and 3 N*m


def _fasten(**screw) -> dict:
    return {"screw": {"mode": "fasten", "target_turns": 5.0, **screw}}


@dataclass
class Run:
    result: Result
    reason: str
    names: list[str]
    turned_at_failure: float  # the controller's turned angle when the first failure came [rad]
    retracts: list[tuple[bool, bool]] = field(default_factory=list)  # (gripper closed, engaged)
    peak_force_N: float = 0.0  # filtered, tool frame, the whole run
    raw_peak_force_N: float = 0.0  # unfiltered
    retract_peak_force_N: float = 0.0  # unfiltered, while retracting
    metrics: dict = field(default_factory=dict)
    truth: dict = field(default_factory=dict)
    back_out_failure: str = ""


def _run(make_rig, sim: dict, controller: dict, max_t: float = 300.0) -> Run:
    rig = make_rig(sim=sim, controller=controller, record=False)
    give_true_payload(rig)
    sm, b = rig.cycle.sm, rig.backend
    rig.cycle.start_assembly()
    step(rig)
    rig.track_peaks = True
    run = Run(Result.NONE, "", [], math.nan)
    prev = None
    while not sm.finished and b.t < max_t:
        step(rig)
        f = float(np.linalg.norm(rig.cycle.wrench_raw_tool[:3]))
        run.raw_peak_force_N = max(run.raw_peak_force_N, f)
        if sm.phase == Phase.RETRACT:
            run.retract_peak_force_N = max(run.retract_peak_force_N, f)
        if sm.result != Result.NONE and math.isnan(run.turned_at_failure):
            run.turned_at_failure = sm.turned
        if sm.phase != prev and sm.phase == Phase.RETRACT:
            run.retracts.append((b.gripper.closed, bool(b.truth()["engaged"])))
        prev = sm.phase
    assert sm.finished, f"not finished in {max_t} s: {sm.phase}"
    run.result, run.reason = sm.result, sm.reason
    run.names = [p["name"] for p in sm.phases()]
    run.peak_force_N = math.sqrt(rig.peak_force_sq)
    run.metrics, run.truth = dict(sm.metrics), b.truth()
    run.back_out_failure = sm.fasten.back_out_failure
    return run


def _sim(seed: int, **faults) -> dict:
    return {"seed": seed, "thread": {"start_phase": "random"}, "faults": faults}


def _assert_backed_out_and_taken_away(run: Run) -> None:
    after = run.names[run.names.index("back_out") :]
    assert after[-2:] == ["retract", "done"] and "release" not in after
    assert run.retracts == [(True, False)]  # gripped, out of the thread, when the arm left
    assert not run.truth["engaged"] and run.truth["gripper_closed"]
    assert run.metrics["bolt_left_in_hole"] == 0.0 and run.back_out_failure == ""
    assert run.metrics["backed_out_turns"] >= run.turned_at_failure / TWO_PI - 0.05
    _assert_gentle(run)


def _assert_gentle(run: Run) -> None:
    assert run.peak_force_N < PEAK_N
    assert run.raw_peak_force_N < PEAK_N
    assert run.retract_peak_force_N < 2.0  # nothing pulled on the thread


@pytest.mark.slow
@pytest.mark.parametrize("after_rad", [0.0, 8.0, 14.0], ids=["first-turn", "1-regrip", "2-regrips"])
def test_cross_threading_is_caught_backed_out_and_taken_away(make_rig, after_rad):
    sim = _sim(2, cross_thread=True, cross_thread_after_rad=after_rad)
    run = _run(make_rig, sim, _fasten())
    assert run.result == Result.CROSS_THREAD, run.reason
    screw = run.names.index("screw_in")
    regrips = run.names[screw : run.names.index("back_out")].count("regrip")
    assert regrips == {0.0: 0, 8.0: 1, 14.0: 2}[after_rad]
    assert after_rad < run.turned_at_failure < after_rad + TWO_PI  # within a turn of the damage
    assert "regrip" in run.names[run.names.index("back_out") :] or after_rad == 0.0
    _assert_backed_out_and_taken_away(run)


@pytest.mark.slow
@pytest.mark.parametrize("k", [3.8e5, 1e6])
def test_a_cross_threaded_bolt_on_a_stiff_thread_is_turned_back_past_the_start_ramp(make_rig, k):
    """The back-out ends back_out_clear_rad past where the thread took the bolt: short of it,
    in the start ramp's play, the axial force is zero while the thread still holds, and a
    retract from there pulled 61-70 N on a 3.8e5-5.8e5 N/m thread (campaign trials 101, 125)."""
    from pipebolt.cell_options import stiffness_overrides

    sim = {**_sim(2, cross_thread=True), **stiffness_overrides(k)}
    run = _run(make_rig, sim, _fasten())
    assert run.result == Result.CROSS_THREAD, run.reason
    _assert_backed_out_and_taken_away(run)


@pytest.mark.slow
@pytest.mark.parametrize("after_rad", [1.0, 8.0], ids=["first-turn", "1-regrip"])
def test_a_jam_is_caught_backed_out_and_taken_away(make_rig, after_rad):
    run = _run(make_rig, _sim(5, jam=True, jam_after_rad=after_rad), _fasten())
    assert run.result == Result.JAM, run.reason
    assert "stalled" in run.reason
    assert after_rad < run.turned_at_failure < after_rad + 1.0
    _assert_backed_out_and_taken_away(run)


@pytest.mark.slow
def test_on_failure_release_leaves_the_cross_threaded_bolt_in_and_lets_go_first(make_rig):
    sim = _sim(2, cross_thread=True, cross_thread_after_rad=8.0)
    run = _run(make_rig, sim, _fasten(on_failure="release"))
    assert run.result == Result.CROSS_THREAD
    assert run.names[-4:] == ["screw_in", "release", "retract", "done"]
    assert run.retracts == [(False, True)]  # open, the bolt in the thread, when the arm left
    assert run.truth["engaged"] and not run.truth["gripper_closed"]
    assert run.metrics["bolt_left_in_hole"] == 1.0
    _assert_gentle(run)


@pytest.mark.slow
@pytest.mark.parametrize("after_rad", [1.0, 8.0], ids=["first-turn", "1-regrip"])
def test_a_gripper_too_weak_for_a_jam_slips_and_is_told_apart(make_rig, after_rad):
    # 10 N of grip: 0.5 * 10 N * 12 mm = 0.06 N*m, below the 0.1 N*m screwing torque
    sim = {**_sim(5, jam=True, jam_after_rad=after_rad), "gripper": {"holding_force_N": 10.0}}
    run = _run(make_rig, sim, _fasten())
    assert run.result == Result.GRIPPER_SLIP, run.reason
    assert "slipped in the gripper" in run.reason
    assert 0.0 < run.truth["gripper_slip_rad"] < 1.0  # caught within two checks of slipping
    assert run.names[-4:] == ["screw_in", "release", "retract", "done"]  # not turned on
    assert run.retracts == [(False, True)] and run.metrics["bolt_left_in_hole"] == 1.0
    _assert_gentle(run)


@pytest.mark.slow
def test_a_weak_gripper_runs_a_free_thread_down_without_slipping(make_rig):
    run = _run(make_rig, {**_sim(4), "gripper": {"holding_force_N": 10.0}}, _fasten())
    assert run.result == Result.OK, run.reason
    assert run.truth["gripper_slip_rad"] == 0.0
    assert run.metrics["engaged_turns"] >= 5.0


# ---- the slip kernel on its own --------------------------------------------------------------
AXIS = (0.0, 0.0, -1.0)  # the bolt axis in the hole frame: into the plate


def _axial(w: np.ndarray) -> float:
    return float(w[3:] @ np.array(AXIS))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_gripper_passes_on_at_most_its_holding_torque_and_then_slips(sign):
    S = initial_state()
    w = np.array([1.0, 2.0, 3.0, 0.0, 0.0, 0.0])
    w[3:] = sign * 0.05 * np.array(AXIS)  # below the limit: unchanged, holding
    _gripper_slip(S, w, *AXIS, 0.1)
    assert S[SLIP] == 0.0 and _axial(w) == pytest.approx(sign * 0.05)
    w[3:] = sign * 0.3 * np.array(AXIS) + np.array([0.02, -0.01, 0.0])  # above: clamped
    _gripper_slip(S, w, *AXIS, 0.1)
    assert S[SLIP] == -sign  # the tool turns past the bolt, against the thread's torque
    assert _axial(w) == pytest.approx(sign * 0.1)
    assert w[3:5] == pytest.approx([0.02, -0.01])  # the tilt moments are the thread's
    assert w[:3].tolist() == [1.0, 2.0, 3.0]
    w[3:] = 0.0  # slipping, the bolt stands still: the gripper's friction is still there
    _gripper_slip(S, w, *AXIS, 0.1)
    assert _axial(w) == pytest.approx(sign * 0.1)


# ---- a force cap in fasten mode: let go of it first ---------------------------------------------
def _spike(phase: str, samples: int, delay_s: float) -> dict:
    return {
        "sensor_spike": True,
        "spike_samples": samples,
        "fault_at": phase,
        "fault_delay_s": delay_s,
    }


@pytest.mark.slow
def test_a_force_cap_in_the_backspin_lets_go_of_the_bolt_before_the_retract(make_rig):
    run = _run(make_rig, _sim(2, **_spike("backspin", 1, 0.2)), _fasten())
    assert run.result == Result.FORCE_LIMIT, run.reason
    assert run.names[-4:] == ["backspin", "release", "retract", "done"]
    assert run.retracts == [(False, False)]  # it had not caught: it lies on the crest, let go of
    assert run.metrics["bolt_left_in_hole"] == 1.0


@pytest.mark.slow
def test_a_cap_violated_all_through_the_release_does_not_skip_it(make_rig):
    # 250 samples of +300 N from 1 s into screw_in: the cap is violated every cycle while the
    # gripper opens (0.2 s) and settles (0.1 s); the release goes on, then the arm retracts
    run = _run(make_rig, _sim(2, **_spike("screw_in", 250, 1.0)), _fasten())
    assert run.result == Result.FORCE_LIMIT, run.reason
    assert run.names[-4:] == ["screw_in", "release", "retract", "done"]
    assert run.retracts == [(False, True)]  # open, the bolt in the thread
    assert run.truth["engaged"] and not run.truth["gripper_closed"]
    assert run.retract_peak_force_N < 2.0


@pytest.mark.slow
def test_a_back_out_that_fails_releases_the_bolt_and_says_so(make_rig):
    # cross-threaded from the start; a force cap 0.3 s into the back-out
    faults = {**_spike("back_out", 1, 0.3), "cross_thread": True}
    run = _run(make_rig, _sim(2, **faults), _fasten())
    assert run.result == Result.CROSS_THREAD  # the first failure's cause is kept
    assert run.names[-4:] == ["back_out", "release", "retract", "done"]
    assert "above the cap" in run.back_out_failure
    assert run.retracts == [(False, True)]  # let go of, still in the thread
    assert run.metrics["bolt_left_in_hole"] == 1.0 and run.truth["engaged"]
