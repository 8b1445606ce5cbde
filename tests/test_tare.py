"""The tare at the end of the approach: the bias error the controller carries (drift since the
calibration, a bad bias) is measured in free space and removed; the payload stays."""

from __future__ import annotations

import numpy as np
import pytest

from controller.assembly import Phase
from controller.gravity import PayloadParams
from controller.tare import Tare
from pipebolt.rig import give_true_payload, run_until

ERR = np.array([0.5, -0.3, 0.4, 0.02, -0.01, 0.015])  # bias error handed to the controller


def _rig_with_bias_error(make_rig, tare_s: float):
    rig = make_rig(controller={"task": {"tare_s": tare_s}}, record=False)
    give_true_payload(rig, bias_error=ERR)
    c = rig.cycle
    c.start_assembly()
    assert run_until(rig, lambda: c.sm.phase == Phase.CONTACT, 20.0)
    run_until(rig, lambda: False, 0.05)  # the filter settles; still in free space
    assert c.sm.phase == Phase.CONTACT and c.wrench_tool[2] < 1.0
    return rig


def test_tare_removes_a_bias_error_before_contact(make_rig):
    rig = _rig_with_bias_error(make_rig, 0.2)
    w = rig.cycle.wrench_tool
    assert np.linalg.norm(w[:3]) < 0.05 and np.linalg.norm(w[3:]) < 3e-3
    m = rig.cycle.sm.metrics
    assert m["tare_force_N"] == pytest.approx(np.linalg.norm(ERR[:3]), abs=0.03)
    assert m["tare_torque_Nm"] == pytest.approx(np.linalg.norm(ERR[3:]), abs=2e-3)
    # only the bias moved: the payload is the one the controller had
    assert rig.cycle.payload.mass_kg == rig.backend.payload_true.mass_kg


def test_without_the_tare_the_bias_error_stays_in_the_wrench(make_rig):
    rig = _rig_with_bias_error(make_rig, 0.0)
    assert np.linalg.norm(rig.cycle.wrench_tool[:3]) > 0.5
    assert "tare_force_N" not in rig.cycle.sm.metrics


def test_tare_keeps_the_weight_model_at_other_poses():
    """Readings at one pose with a bias error b: the correction is b, whatever the pose, and
    the corrected payload predicts readings at another pose exactly."""
    import pinocchio as pin

    from controller.gravity import gravity_load

    payload = PayloadParams(1.2, np.array([0.0, 0.01, 0.06]), np.zeros(3), np.zeros(3))
    true_bias = np.array([0.3, 0.1, -0.2, 0.01, 0.0, -0.02])
    R = pin.SE3.Random().rotation
    t = Tare()
    for _ in range(5):
        t.add(gravity_load(R, payload) + true_bias, R, payload)
    np.testing.assert_allclose(t.correction(), true_bias, atol=1e-12)
    fixed = t.apply(payload)
    R2 = pin.SE3.Random().rotation
    np.testing.assert_allclose(
        gravity_load(R2, fixed) + np.concatenate([fixed.force_bias_N, fixed.torque_bias_Nm]),
        gravity_load(R2, payload) + true_bias,
        atol=1e-12,
    )
