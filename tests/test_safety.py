"""The safety supervisor: every watchdog and cap of SafetyMonitor directly, then properties of
the control cycle on the simulator (hypothesis): random wrench streams, gain changes and command
sequences never take the command out of the correction clamp, the speed limits or the workspace
box, and a cap violation always ends in an abort with the right code.

Hypothesis profiles: "ci" (default, derandomized: the same examples every run, < 60 s on a
shared 2-core machine) and "deep" (random, many more examples): PIPEBOLT_HYPOTHESIS=deep.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.admittance import check_stability
from controller.assembly import Phase, Result
from controller.config import GainsConfig, SafetyConfig
from controller.cycle import Mode
from controller.errors import ConfigError, UnstableGainsError
from controller.safety import SafetyMonitor
from pipebolt.rig import give_true_payload, run_until, step

settings.register_profile(
    "ci",
    max_examples=12,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
settings.register_profile(
    "deep",
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
settings.load_profile(os.environ.get("PIPEBOLT_HYPOTHESIS", "ci"))

CFG = SafetyConfig()
NAMES = ["j1", "j2", "j3", "j4", "j5", "j6"]
LOWER, UPPER = -np.full(6, 3.0), np.full(6, 3.0)


def monitor(cfg: SafetyConfig = CFG, max_step=None) -> SafetyMonitor:
    return SafetyMonitor(cfg, LOWER, UPPER, NAMES, max_step)


# ---- force and torque caps ------------------------------------------------------------------
def test_force_at_the_cap_passes_and_just_above_aborts():
    m = monitor()
    assert m.check_wrench(np.array([CFG.max_force_N, 0, 0, 0, 0, 0])) is None
    assert m.check_wrench(np.array([0, 24.0, 32.0, 0, 0, 0])) is None  # |f| = 40 exactly
    above = np.array([0, 0, math.nextafter(CFG.max_force_N, math.inf), 0, 0, 0])
    result, reason = m.check_wrench(above)
    assert result == Result.FORCE_LIMIT
    assert reason == "|force| = 40.0 N above the cap 40 N"


def test_torque_at_the_cap_passes_and_just_above_aborts():
    m = monitor()
    assert m.check_wrench(np.array([0, 0, 0, 0, 0, CFG.max_torque_Nm])) is None
    assert m.check_wrench(np.array([0, 0, 0, 1.8, 2.4, 0])) is None  # |t| = 3 exactly
    result, reason = m.check_wrench(np.array([0, 0, 0, 0, -3.01, 0]))
    assert result == Result.FORCE_LIMIT
    assert reason == "|torque| = 3.01 N*m above the cap 3 N*m"


def test_force_is_reported_before_torque():
    result, reason = monitor().check_wrench(np.array([50.0, 0, 0, 5.0, 0, 0]))
    assert result == Result.FORCE_LIMIT and reason.startswith("|force| = 50.0 N")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("axis", range(6))
def test_a_non_finite_wrench_element_aborts(axis, bad):
    w = np.zeros(6)
    w[axis] = bad
    result, reason = monitor().check_wrench(w)
    assert result == Result.FORCE_LIMIT
    assert ("|force|" if axis < 3 else "|torque|") in reason
    assert ("nan" if math.isnan(bad) else "inf") in reason


def test_the_caps_follow_the_configuration_and_accept_lists():
    m = monitor(SafetyConfig(max_force_N=10.0, max_torque_Nm=0.5))
    assert m.check_wrench([10.0, 0, 0, 0, 0, 0.5]) is None
    assert m.check_wrench([10.5, 0, 0, 0, 0, 0])[1] == "|force| = 10.5 N above the cap 10 N"


# ---- sensor staleness -----------------------------------------------------------------------
def test_a_fresh_sample_resets_the_staleness_clock():
    m = monitor()
    m.reset(0.0)
    assert m.check_sensor(5.0, fresh=True) is None
    assert m.last_fresh_t == 5.0
    assert m.check_sensor(5.0 + CFG.sensor_timeout_s, fresh=False) is None


def test_staleness_exactly_at_the_timeout_passes_one_cycle_more_faults():
    """Robot time is cycles * dt in floats: 1.02 - 1.0 is 0.020000000000000018 > 0.02, which
    must still count as exactly the 20 ms timeout, not beyond it."""
    dt = 0.001
    m = monitor()
    m.reset(1000 * dt)
    for k in range(1001, 1021):  # 20 stale cycles: the timeout exactly
        assert m.check_sensor(k * dt, fresh=False) is None, k
    result, reason = m.check_sensor(1021 * dt, fresh=False)
    assert result == Result.SENSOR_FAULT
    assert reason == "no fresh F/T sample for 21 ms (limit 20 ms)"


def test_staleness_is_measured_from_reset():
    m = monitor(SafetyConfig(sensor_timeout_s=0.005))
    m.reset(2.0)
    assert m.check_sensor(2.005, fresh=False) is None
    assert m.check_sensor(2.0051, fresh=False)[0] == Result.SENSOR_FAULT


# ---- joint limits ---------------------------------------------------------------------------
def test_joint_limit_margin_boundaries():
    m = monitor()
    margin = CFG.joint_limit_margin_rad
    np.testing.assert_allclose(m.lower, LOWER + margin)
    np.testing.assert_allclose(m.upper, UPPER - margin)
    assert m.check_joints(m.lower.copy()) is None  # on the margin: still allowed
    assert m.check_joints(m.upper.copy()) is None
    for i in range(6):
        q = np.zeros(6)
        q[i] = np.nextafter(m.upper[i], np.inf)
        result, reason = m.check_joints(q)
        assert result == Result.JOINT_LIMIT
        assert reason == f"joint {NAMES[i]} at +2.990 rad is within 0.01 rad of its limit"
        q[i] = np.nextafter(m.lower[i], -np.inf)
        assert m.check_joints(q)[1].startswith(f"joint {NAMES[i]} at -2.990 rad")


def test_skip_last_leaves_the_wrist_to_the_state_machine():
    m = monitor()
    q = np.zeros(6)
    q[5] = 10.0  # far past the wrist's limit
    assert m.check_joints(q)[0] == Result.JOINT_LIMIT
    assert m.check_joints(q, skip_last=True) is None
    q[4] = -10.0  # the other joints are still checked
    assert "joint j5" in m.check_joints(q, skip_last=True)[1]


def test_a_nan_joint_is_a_joint_limit():
    q = np.zeros(6)
    q[2] = math.nan
    assert monitor().check_joints(q)[0] == Result.JOINT_LIMIT


# ---- tracking error -------------------------------------------------------------------------
def test_tracking_error_at_the_limit_passes_and_beyond_faults():
    m = monitor()
    q_cmd = np.zeros(6)
    limit = CFG.max_tracking_error_rad
    assert m.check_tracking(np.full(6, limit), q_cmd) is None
    assert m.check_tracking(np.full(6, -limit), q_cmd) is None
    q = np.zeros(6)
    q[3] = -0.15
    result, reason = m.check_tracking(q, q_cmd)
    assert result == Result.TRACKING_ERROR
    assert reason == "joint j4 is 0.150 rad from its command (limit 0.1 rad): drive not following"


def test_a_nan_joint_reading_is_a_tracking_error():
    q = np.zeros(6)
    q[0] = math.nan
    assert monitor().check_tracking(q, np.zeros(6))[0] == Result.TRACKING_ERROR


# ---- workspace box --------------------------------------------------------------------------
def test_no_workspace_box_before_a_run():
    assert monitor().check_workspace(np.array([100.0, 0, 0])) is None


def test_the_workspace_box_spans_start_and_hole_with_the_margin():
    m = monitor(SafetyConfig(workspace_margin_m=0.05))
    m.set_workspace(np.array([0.3, 0.1, 0.6]), np.array([0.58, 0.0, 0.4]))
    np.testing.assert_allclose(m.box_lo, [0.25, -0.05, 0.35])
    np.testing.assert_allclose(m.box_hi, [0.63, 0.15, 0.65])
    assert m.check_workspace(np.array(m.box_lo)) is None  # the faces are inside
    assert m.check_workspace(np.array(m.box_hi)) is None
    result, reason = m.check_workspace(np.array([0.45, 0.151, 0.5]))
    assert result == Result.WORKSPACE_LIMIT
    assert reason == (
        "commanded tool position (0.450, 0.151, 0.500) m is outside the workspace box "
        "(0.250..0.630, -0.050..0.150, 0.350..0.650) m: start and nominal hole grown by 0.05 m"
    )
    assert m.check_workspace(np.array([math.nan, 0.0, 0.5]))[0] == Result.WORKSPACE_LIMIT


# ---- joint speed limit ----------------------------------------------------------------------
def test_the_joint_step_is_scaled_back_along_its_direction():
    m = monitor(max_step=np.full(6, 0.002))
    prev = np.zeros(6)
    small = np.array([0.002, -0.001, 0, 0, 0, 0])
    assert m.limit_joint_step(small, prev) is small
    limited = m.limit_joint_step(np.array([0.01, -0.005, 0, 0, 0, 0.0]), prev)
    np.testing.assert_allclose(limited, [0.002, -0.001, 0, 0, 0, 0])


def test_no_or_non_positive_step_limits_mean_no_limit():
    big = np.full(6, 5.0)
    assert monitor().limit_joint_step(big, np.zeros(6)) is big
    m = monitor(max_step=np.array([0.0, math.inf, 1, 1, 1, 1]))
    np.testing.assert_allclose(m.limit_joint_step(big, np.zeros(6)), [1.0] * 6)
