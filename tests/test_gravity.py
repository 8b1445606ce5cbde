"""Gravity compensation: no-contact zero, contact sign, wrench transform."""

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from controller.errors import ConfigError
from controller.gravity import (
    G,
    PayloadParams,
    compensate,
    compensation_map,
    gravity_load,
    transform_wrench,
)

PARAMS = PayloadParams(
    mass_kg=1.2,
    com_m=(0.002, -0.003, 0.045),
    force_bias_N=(1.5, -2.0, 3.0),
    torque_bias_Nm=(0.05, -0.03, 0.02),
)
SLOPE = pin.exp3(np.radians(5.0) * np.array([0.6, 0.8, 0.0]))  # 5 deg roadway slope
TILTED = dataclasses.replace(PARAMS, gravity_dir_base=SLOPE @ np.array([0.0, 0.0, -1.0]))


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return pin.Quaternion(*(q / np.linalg.norm(q))).toRotationMatrix()


def raw_reading(R: np.ndarray, params: PayloadParams, contact_sensor=None) -> np.ndarray:
    """What the sensor reads: weight + bias + reaction of the environment (= -applied wrench)."""
    bias = np.concatenate([params.force_bias_N, params.torque_bias_Nm])
    contact = np.zeros(6) if contact_sensor is None else contact_sensor
    return gravity_load(R, params) + bias - contact


def test_gravity_load_level_identity_pose_by_hand():
    # sensor z up on level ground: the weight reads -m g on z, torque c x f
    f = np.array([0.0, 0.0, -PARAMS.mass_kg * G])
    expected = np.concatenate([f, np.cross(PARAMS.com_m, f)])
    np.testing.assert_allclose(gravity_load(np.eye(3), PARAMS), expected, atol=1e-12)


def test_gravity_load_matches_paper_eq_11():
    R = random_rotation(np.random.default_rng(3))
    n, o, a = R[:, 0], R[:, 1], R[:, 2]
    Lx, Ly, Lz = PARAMS.com_m
    weight = -PARAMS.mass_kg * G  # paper writes G along +z of the world; ours is (0, 0, -m g)
    eq11 = weight * np.array(
        [n[2], o[2], a[2], a[2] * Ly - o[2] * Lz, n[2] * Lz - a[2] * Lx, o[2] * Lx - n[2] * Ly]
    )
    np.testing.assert_allclose(gravity_load(R, PARAMS), eq11, atol=1e-12)


@pytest.mark.parametrize("params", [PARAMS, TILTED], ids=["level", "tilted-5deg"])
def test_compensated_wrench_is_zero_without_contact(params):
    rng = np.random.default_rng(0)
    for _ in range(200):
        R = random_rotation(rng)
        np.testing.assert_allclose(compensate(raw_reading(R, params), R, params), 0.0, atol=1e-12)


def test_level_params_do_not_compensate_a_tilted_gravity():
    R = random_rotation(np.random.default_rng(1))
    residual = compensate(raw_reading(R, TILTED), R, PARAMS)
    assert np.linalg.norm(residual[:3]) > 0.5  # 5 deg of 11.8 N is about 1 N


def test_contact_at_tool_tip_is_recovered_with_documented_sign():
    # tool tip 0.15 m out along sensor z, tool frame turned 30 deg about z
    sensor_M_tool = pin.SE3(
        pin.exp3(np.array([0.0, 0.0, np.radians(30.0)])), np.array([0.01, 0.0, 0.15])
    )
    applied_tool = np.array([0.0, 0.0, 5.0, 0.0, 0.0, 0.1])  # push into the hole, turn in
    # hand computation of the same wrench at the sensor origin
    R, p = sensor_M_tool.rotation, sensor_M_tool.translation
    f_sensor = R @ applied_tool[:3]
    applied_sensor = np.concatenate([f_sensor, np.cross(p, f_sensor) + R @ applied_tool[3:]])
    rng = np.random.default_rng(2)
    for _ in range(20):
        rot = random_rotation(rng)
        raw = raw_reading(rot, TILTED, applied_sensor)
        wrench_sensor = compensate(raw, rot, TILTED)
        np.testing.assert_allclose(wrench_sensor, applied_sensor, atol=1e-12)
        wrench_tool = transform_wrench(wrench_sensor, sensor_M_tool)
        np.testing.assert_allclose(wrench_tool, applied_tool, atol=1e-12)
        assert wrench_tool[2] > 0.0 and wrench_tool[5] > 0.0


def test_transform_wrench_by_hand():
    rng = np.random.default_rng(4)
    aMb = pin.SE3(random_rotation(rng), rng.normal(size=3))
    wrench_a = rng.normal(size=6)
    R, p = aMb.rotation, aMb.translation
    f_b = R.T @ wrench_a[:3]
    t_b = R.T @ (wrench_a[3:] - np.cross(p, wrench_a[:3]))
    wrench_b = transform_wrench(wrench_a, aMb)
    np.testing.assert_allclose(wrench_b, np.concatenate([f_b, t_b]), atol=1e-12)
    np.testing.assert_allclose(transform_wrench(wrench_b, aMb.inverse()), wrench_a, atol=1e-12)


def test_compensation_map_is_compensate_then_transform_wrench():
    rng = np.random.default_rng(11)
    for _ in range(20):
        params = PayloadParams(
            mass_kg=rng.uniform(0.0, 5.0),
            com_m=rng.normal(scale=0.05, size=3),
            force_bias_N=rng.normal(scale=5.0, size=3),
            torque_bias_Nm=rng.normal(scale=0.3, size=3),
            gravity_dir_base=random_rotation(rng) @ np.array([0.0, 0.0, -1.0]),
        )
        sMt = pin.SE3(random_rotation(rng), rng.normal(scale=0.2, size=3))
        A, weight_base = compensation_map(params, sMt)
        assert A.shape == (6, 10)
        np.testing.assert_array_equal(weight_base, params.mass_kg * G * params.gravity_dir_base)
        for _ in range(5):
            R = random_rotation(rng)
            raw = raw_reading(R, params, contact_sensor=rng.normal(scale=10.0, size=6))
            u = np.concatenate([weight_base @ R, raw, [1.0]])
            expected = transform_wrench(compensate(raw, R, params), sMt)
            np.testing.assert_allclose(A @ u, expected, rtol=0, atol=1e-12)


def test_pure_translation_moves_torque_only():
    aMb = pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.2]))
    wrench_b = transform_wrench(np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]), aMb)
    # 1 N along x acting at a's origin is, about a point 0.2 m up z, a torque of -0.2 N*m about y
    np.testing.assert_allclose(wrench_b, [1.0, 0.0, 0.0, 0.0, -0.2, 0.0], atol=1e-15)


def test_compensate_does_not_modify_its_inputs():
    R = random_rotation(np.random.default_rng(5))
    raw = raw_reading(R, PARAMS)
    raw_copy, R_copy = raw.copy(), R.copy()
    compensate(raw, R, PARAMS)
    np.testing.assert_array_equal(raw, raw_copy)
    np.testing.assert_array_equal(R, R_copy)


def test_params_are_frozen_and_normalised():
    params = PayloadParams(1.0, [0, 0, 0.1], [0, 0, 0], [0, 0, 0], gravity_dir_base=(0, 0, -1.0005))
    assert np.linalg.norm(params.gravity_dir_base) == pytest.approx(1.0, abs=1e-15)
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.mass_kg = 2.0
    with pytest.raises(ValueError):
        params.com_m[0] = 1.0  # read-only array
    assert params == PayloadParams(1.0, [0, 0, 0.1], [0, 0, 0], [0, 0, 0], (0, 0, -1))
    assert params != dataclasses.replace(params, mass_kg=1.1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"mass_kg": -1.0}, "mass_kg"),
        ({"mass_kg": float("nan")}, "mass_kg"),
        ({"com_m": (0.0, 0.0)}, "com_m must have 3"),
        ({"force_bias_N": (0.0, np.inf, 0.0)}, "force_bias_N must be finite"),
        ({"torque_bias_Nm": np.zeros(4)}, "torque_bias_Nm must have 3"),
        ({"gravity_dir_base": (0.0, 0.0, -2.0)}, "unit vector"),
    ],
)
def test_params_validation(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        dataclasses.replace(PARAMS, **kwargs)
