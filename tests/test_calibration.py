"""Payload identification: accuracy under Axia80-level noise, six-point, errors."""

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from controller.calibration import (
    MIN_POSES,
    identify_lstsq,
    identify_six_point,
    six_point_orientations,
    spread_orientations,
    synthetic_samples,
)
from controller.errors import CalibrationError
from controller.gravity import PayloadParams

PARAMS = PayloadParams(
    mass_kg=1.2,
    com_m=(0.002, -0.003, 0.045),
    force_bias_N=(1.5, -2.0, 3.0),
    torque_bias_Nm=(0.05, -0.03, 0.02),
)
NOISE_F, NOISE_T = 0.03, 0.001  # Axia80-level noise std [N], [N*m]
SEEDS = range(10)
SLOPE_DIR = pin.exp3(np.radians(5.0) * np.array([1.0, 0.0, 0.0])) @ np.array([0.0, 0.0, -1.0])


def assert_close_to(params: PayloadParams, truth: PayloadParams) -> None:
    assert abs(params.mass_kg - truth.mass_kg) / truth.mass_kg < 0.01
    assert np.linalg.norm(params.com_m - truth.com_m) < 1e-3
    assert np.abs(params.force_bias_N - truth.force_bias_N).max() < 0.05
    assert np.abs(params.torque_bias_Nm - truth.torque_bias_Nm).max() < 0.005


def noisy(n: int, seed: int, params: PayloadParams = PARAMS):
    rng = np.random.default_rng(seed)
    rots = spread_orientations(n, rng, params.gravity_dir_base)
    return rots, synthetic_samples(rots, params, NOISE_F, NOISE_T, rng)


@pytest.mark.parametrize("seed", SEEDS)
def test_lstsq_recovers_parameters_under_noise(seed):
    rots, raw = noisy(12, seed)
    result = identify_lstsq(rots, raw)
    assert_close_to(result.params, PARAMS)
    assert result.method == "lstsq" and result.n_poses == 12
    assert result.condition_number < 3.0
    # residual norms of 3-vectors with per-axis std sigma: about sigma * sqrt(3)
    assert 0.5 * NOISE_F < result.residual_rms_force_N < 3 * NOISE_F
    assert 0.5 * NOISE_T < result.residual_rms_torque_Nm < 3 * NOISE_T


def test_lstsq_is_exact_without_noise():
    rng = np.random.default_rng(0)
    rots = spread_orientations(MIN_POSES, rng)
    result = identify_lstsq(rots, synthetic_samples(rots, PARAMS, 0.0, 0.0, rng))
    assert result.params.mass_kg == pytest.approx(PARAMS.mass_kg, rel=1e-12)
    np.testing.assert_allclose(result.params.com_m, PARAMS.com_m, atol=1e-12)
    np.testing.assert_allclose(result.params.force_bias_N, PARAMS.force_bias_N, atol=1e-10)
    np.testing.assert_allclose(result.params.torque_bias_Nm, PARAMS.torque_bias_Nm, atol=1e-12)
    assert result.residual_rms_force_N < 1e-10 and result.residual_rms_torque_Nm < 1e-12


@pytest.mark.parametrize("seed", SEEDS)
def test_gravity_direction_estimation_recovers_a_5_degree_slope(seed):
    truth = dataclasses.replace(PARAMS, gravity_dir_base=SLOPE_DIR)
    rots, raw = noisy(12, seed, truth)
    result = identify_lstsq(rots, raw, estimate_gravity_dir=True)
    assert_close_to(result.params, truth)
    d = result.params.gravity_dir_base
    assert np.degrees(np.arccos(np.clip(d @ SLOPE_DIR, -1, 1))) < 0.2
    tilt = np.degrees(np.arccos(-d[2]))
    assert tilt == pytest.approx(5.0, abs=0.2)
    # assuming level ground instead leaves the slope in the residuals
    level = identify_lstsq(rots, raw)
    assert level.residual_rms_force_N > 5 * result.residual_rms_force_N


def test_known_tilted_direction_can_be_given():
    truth = dataclasses.replace(PARAMS, gravity_dir_base=SLOPE_DIR)
    rots, raw = noisy(12, 0, truth)
    result = identify_lstsq(rots, raw, gravity_dir_base=SLOPE_DIR)
    assert_close_to(result.params, truth)
    np.testing.assert_allclose(result.params.gravity_dir_base, SLOPE_DIR)


@pytest.mark.parametrize("seed", range(5))
def test_six_point_equals_lstsq_without_noise(seed):
    rng = np.random.default_rng(seed)
    rots = six_point_orientations(rng)
    raw = synthetic_samples(rots, PARAMS, 0.0, 0.0, rng)
    six, ls = identify_six_point(rots, raw), identify_lstsq(rots, raw)
    assert six.method == "six-point" and six.n_poses == 6
    assert six.params.mass_kg == pytest.approx(ls.params.mass_kg, rel=1e-12)
    assert six.params.mass_kg == pytest.approx(PARAMS.mass_kg, rel=1e-12)
    for name in ("com_m", "force_bias_N", "torque_bias_Nm"):
        np.testing.assert_allclose(getattr(six.params, name), getattr(ls.params, name), atol=1e-10)
        np.testing.assert_allclose(getattr(six.params, name), getattr(PARAMS, name), atol=1e-10)
    assert six.condition_number == pytest.approx(ls.condition_number)


def test_six_point_is_close_under_noise():
    rng = np.random.default_rng(7)
    rots = six_point_orientations(rng)
    raw = synthetic_samples(rots, PARAMS, NOISE_F, NOISE_T, rng)
    assert_close_to(identify_six_point(rots, raw).params, PARAMS)


def test_six_point_poses_read_the_weight_negative_on_the_up_axis():
    rots = six_point_orientations()
    raw = synthetic_samples(rots, dataclasses.replace(PARAMS, com_m=np.zeros(3)), 0, 0, None)
    weight = PARAMS.mass_kg * 9.80665
    for i, axis in enumerate([2, 2, 0, 0, 1, 1]):
        sign = -1 if i % 2 == 0 else 1
        assert raw[i, axis] - PARAMS.force_bias_N[axis] == pytest.approx(sign * weight)


def test_spread_orientations_are_rotations_spread_over_the_sphere():
    rots = spread_orientations(12, np.random.default_rng(0))
    assert rots.shape == (12, 3, 3)
    np.testing.assert_allclose(
        rots.transpose(0, 2, 1) @ rots, np.broadcast_to(np.eye(3), rots.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(rots), 1.0)
    g_sensor = rots.transpose(0, 2, 1) @ np.array([0.0, 0.0, -1.0])
    cos = g_sensor @ g_sensor.T
    min_angle = np.degrees(np.arccos(np.max(cos - 2 * np.eye(12))))
    assert min_angle > 45.0  # 12 points on a sphere: about 60 deg apart at best


# ---- errors -------------------------------------------------------------------------


def test_too_few_poses():
    rots, raw = noisy(2, 0)
    with pytest.raises(CalibrationError, match=r"2 poses given; .* at least 3"):
        identify_lstsq(rots, raw)


@pytest.mark.parametrize(
    ("rots_shape", "raw_shape", "match"),
    [
        ((12, 3), (12, 6), r"rot_base_sensor must have shape \(N, 3, 3\)"),
        ((12, 3, 3), (12, 5), r"raw must have shape \(N, 6\) = \(12, 6\)"),
        ((12, 3, 3), (11, 6), r"raw must have shape \(N, 6\) = \(12, 6\)"),
    ],
)
def test_wrong_shapes(rots_shape, raw_shape, match):
    rots, raw = noisy(12, 0)
    rots = rots.reshape(12, 9)[:, :3] if rots_shape == (12, 3) else rots
    raw = np.zeros(raw_shape)
    with pytest.raises(CalibrationError, match=match):
        identify_lstsq(rots, raw)


def test_non_finite_values_name_the_row():
    rots, raw = noisy(12, 0)
    raw[4, 2] = np.nan
    with pytest.raises(CalibrationError, match="raw row 5 has non-finite"):
        identify_lstsq(rots, raw)
    rots, raw = noisy(12, 0)
    rots[7, 0, 0] = np.inf
    with pytest.raises(CalibrationError, match="rot_base_sensor row 8 has non-finite"):
        identify_lstsq(rots, raw)


def test_non_rotation_matrix_names_the_row():
    rots, raw = noisy(12, 0)
    rots[3] = -rots[3]  # det -1
    with pytest.raises(CalibrationError, match="row 4 is not a rotation matrix"):
        identify_lstsq(rots, raw)


@pytest.mark.parametrize("estimate", [False, True])
def test_near_zero_mass(estimate):
    rots = spread_orientations(12, np.random.default_rng(0))
    light = dataclasses.replace(PARAMS, mass_kg=0.001)
    raw = synthetic_samples(rots, light, 0.0, 0.0, None)
    with pytest.raises(CalibrationError, match=r"mass 0\.001 kg is below the minimum"):
        identify_lstsq(rots, raw, estimate_gravity_dir=estimate)


def test_negative_mass_points_to_the_sign_convention():
    rots, raw = noisy(12, 0)
    with pytest.raises(CalibrationError, match="opposite sign"):
        identify_lstsq(rots, -raw)


def test_identical_poses_are_degenerate():
    rots, raw = noisy(12, 0)
    rots[:] = rots[0]
    with pytest.raises(
        CalibrationError, match=r"condition number \S+ > 100; spread the orientations"
    ):
        identify_lstsq(rots, raw)


def test_turning_about_gravity_only_is_degenerate():
    # yaw about the vertical keeps the weight on the same sensor axis: weight and bias mix
    rots = np.array([pin.exp3(np.array([0.0, 0.0, a])) for a in np.linspace(0, 3, 12)])
    raw = synthetic_samples(rots, PARAMS, NOISE_F, NOISE_T, np.random.default_rng(0))
    with pytest.raises(CalibrationError, match="degenerate for the force fit"):
        identify_lstsq(rots, raw)


def test_tilting_about_one_axis_cannot_find_the_gravity_direction():
    rots = np.array([pin.exp3(np.array([a, 0.0, 0.0])) for a in np.linspace(0, 6, 12)])
    raw = synthetic_samples(rots, PARAMS, 0.0, 0.0, None)
    identify_lstsq(rots, raw)  # direction known: fine
    with pytest.raises(CalibrationError, match="weight and gravity direction"):
        identify_lstsq(rots, raw, estimate_gravity_dir=True)


def test_small_tilts_are_ill_conditioned_and_the_message_says_what_to_do():
    rng = np.random.default_rng(0)
    rots = np.array([pin.exp3(np.radians(0.5) * rng.normal(size=3)) for _ in range(12)])
    raw = synthetic_samples(rots, PARAMS, NOISE_F, NOISE_T, rng)
    with pytest.raises(CalibrationError, match=r"condition number \S+ > 100; spread"):
        identify_lstsq(rots, raw)
    identify_lstsq(rots, raw, max_condition=1e6)  # the threshold is the caller's to relax


@pytest.mark.parametrize("n", [5, 7])
def test_six_point_needs_exactly_six(n):
    rots, raw = noisy(n, 0)
    with pytest.raises(CalibrationError, match=f"exactly 6 poses .* got {n}"):
        identify_six_point(rots, raw)


def test_six_point_wrong_order_names_the_row():
    rots = six_point_orientations(np.random.default_rng(0))
    raw = synthetic_samples(rots, PARAMS, 0.0, 0.0, None)
    order = [0, 1, 3, 2, 4, 5]
    with pytest.raises(
        CalibrationError, match=r"row 3: expected pose 3 \(sensor x up\).*180.0 deg"
    ):
        identify_six_point(rots[order], raw[order])


def test_six_point_tolerance():
    rots = six_point_orientations()
    tilt = pin.exp3(np.radians(8.0) * np.array([1.0, 0.0, 0.0]))
    rots[4] = tilt @ rots[4]
    raw = synthetic_samples(rots, PARAMS, 0.0, 0.0, None)
    with pytest.raises(CalibrationError, match=r"row 5: .*8.0 deg from up \(tolerance 5.0 deg\)"):
        identify_six_point(rots, raw)
    assert identify_six_point(rots, raw, tol_deg=10.0).n_poses == 6


def test_six_point_near_zero_mass():
    rots = six_point_orientations()
    raw = synthetic_samples(rots, dataclasses.replace(PARAMS, mass_kg=0.0), 0.0, 0.0, None)
    with pytest.raises(CalibrationError, match="below the minimum"):
        identify_six_point(rots, raw)
