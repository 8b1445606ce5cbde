"""The control cycle plumbing: stop wins, faults hold, gains change atomically or not at all."""

from __future__ import annotations

import numpy as np
import pytest

from controller.assembly import Phase, Result
from controller.config import GainsConfig
from controller.cycle import Mode
from controller.errors import ConfigError, UnstableGainsError
from pipebolt.rig import give_true_payload, run_until, step


def test_stop_takes_effect_in_the_next_cycle_and_holds(make_rig):
    rig = make_rig(sim={"seed": 2}, record=False)
    give_true_payload(rig)
    c = rig.cycle
    c.start_assembly()
    run_until(rig, lambda: c.sm.phase == Phase.SEARCH, 20)
    run_until(rig, lambda: False, 0.3)
    q_before = c.q_cmd.copy()
    c.stop()
    step(rig)  # the very next cycle
    assert c.mode == Mode.HOLD
    assert c.sm.result == Result.STOPPED and c.sm.phase == Phase.DONE
    np.testing.assert_array_equal(c.q_cmd, q_before)
    for _ in range(200):  # and it keeps holding, whatever the sensor says
        step(rig)
    np.testing.assert_array_equal(c.q_cmd, q_before)


def test_stop_wins_over_a_pending_start(make_rig):
    rig = make_rig(record=False)
    c = rig.cycle
    c.start_assembly()
    c.stop()
    step(rig)
    assert c.mode == Mode.HOLD and c.sm.phase == Phase.IDLE


def test_unstable_gains_are_rejected_and_change_nothing(make_rig):
    rig = make_rig(record=False)
    c = rig.cycle
    before = (c.cfg.gains, c.rule.gains.damping.copy(), c.filter.cutoff_hz)
    bad = GainsConfig(mass=[0.05] * 3 + [0.01, 0.01, 0.002])  # B/M too high for 1 kHz
    with pytest.raises(UnstableGainsError) as exc:
        c.set_gains(bad)
    assert exc.value.field == "damping" or exc.value.field == "mass"
    assert "dt = 0.001 s" in str(exc.value)
    with pytest.raises(ConfigError, match="cutoff"):
        c.set_gains(GainsConfig(filter_cutoff_hz=900.0))
    assert c.cfg.gains == before[0]
    np.testing.assert_array_equal(c.rule.gains.damping, before[1])
    assert c.filter.cutoff_hz == before[2]


def test_accepted_gains_ramp_during_a_run(make_rig):
    rig = make_rig(sim={"seed": 2}, record=False)
    give_true_payload(rig)
    c = rig.cycle
    c.start_assembly()
    run_until(rig, lambda: c.sm.phase == Phase.SEARCH, 20)
    new = GainsConfig(damping=[600.0, 600.0, 600.0, 0.5, 0.5, 0.1])
    c.set_gains(new, ramp_s=0.5)
    assert c.rule.ramping
    run_until(rig, lambda: not c.rule.ramping, 1.0)
    assert c.rule.gains.damping[2] == pytest.approx(600.0)
    assert c.cfg.gains.damping[0] == 600.0


def test_an_equal_rebuilt_mode_tuple_is_no_mode_change(make_rig):
    """The cycle compares the phase's modes and inertia scale by value: a phase that rebuilt
    an equal tuple every cycle must not re-apply the gains (that would cancel this ramp)."""
    rig = make_rig(sim={"seed": 2}, record=False)
    give_true_payload(rig)
    c = rig.cycle
    c.start_assembly()
    run_until(rig, lambda: c.sm.phase == Phase.SEARCH, 20)
    c.set_gains(GainsConfig(damping=[600.0, 600.0, 600.0, 0.5, 0.5, 0.1]), ramp_s=0.5)
    for _ in range(100):
        out = c.sm.out
        out.modes, out.inertia_scale = tuple(list(out.modes)), tuple(list(out.inertia_scale))
        step(rig)
    assert c.sm.phase == Phase.SEARCH and c.rule.ramping


def test_compensated_wrench_is_zero_in_free_space_with_the_true_payload(make_rig):
    rig = make_rig(
        sim={
            "sensor": {
                "noise_force_N": 0.0,
                "noise_torque_Nm": 0.0,
                "quantum_force_N": 0.0,
                "quantum_torque_Nm": 0.0,
                "drift_force_N_per_s": 0.0,
                "drift_torque_Nm_per_s": 0.0,
            }
        },
        record=False,
    )
    give_true_payload(rig)
    for _ in range(5):
        step(rig)
    np.testing.assert_allclose(rig.cycle.wrench_raw_tool, 0.0, atol=1e-9)


@pytest.mark.parametrize(
    ("kind", "result"),
    [
        ("sensor", Result.SENSOR_FAULT),
        ("drive", Result.DRIVE_FAULT),
        ("bus", Result.BUS_FAULT),
        ("gripper", Result.GRIPPER_FAULT),
    ],
)
def test_a_backend_fault_holds_with_the_result_of_what_failed(make_rig, kind, result):
    """Measurement(ok=False): the hold's result code follows Measurement.fault_kind (a drive
    or the bus is not the F/T sensor); the last command is kept."""
    from controller.backend import FaultKind

    rig = make_rig(sim={"seed": 2}, record=False)
    give_true_payload(rig)
    c = rig.cycle
    c.start_assembly()
    run_until(rig, lambda: c.sm.phase == Phase.SEARCH, 20)
    read = rig.backend.read

    def faulty():
        m = read()
        m.ok, m.fault, m.fault_kind = False, f"{kind} failed", FaultKind(kind)
        return m

    rig.backend.read = faulty
    step(rig)
    q_held = c.q_cmd.copy()
    assert c.mode == Mode.HOLD and c.sm.result == result
    assert c.sm.reason == f"backend fault: {kind} failed"
    step(rig)
    np.testing.assert_array_equal(c.q_cmd, q_held)
