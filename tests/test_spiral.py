"""Spirals: eq. 23, pitch per turn, constant path speed, time_to_radius, pitch check."""

import math

import numpy as np
import pytest

from controller.errors import ConfigError, SpiralPitchError
from controller.spiral import (
    ArchimedeanSpiral,
    ConstantSpeedSpiral,
    check_pitch,
    planned_path,
)


def test_eq23_values():
    s = ArchimedeanSpiral(v=0.001, w=2.0)
    for t in (0.0, 0.3, 1.7, 12.5):
        x, y = s.position(t)
        assert x == pytest.approx(0.001 * t * math.sin(2.0 * t))
        assert y == pytest.approx(0.001 * t * math.cos(2.0 * t))
        assert s.radius(t) == pytest.approx(math.hypot(x, y))
    assert s.pitch == pytest.approx(2 * math.pi * 0.001 / 2.0)


def test_eq23_path_speed_grows_with_radius():
    s = ArchimedeanSpiral(v=0.001, w=2.0)
    h = 1e-6
    for t in (0.5, 5.0, 20.0):
        fd = np.hypot(*np.subtract(s.position(t + h), s.position(t - h))) / (2 * h)
        assert s.path_speed(t) == pytest.approx(fd, rel=1e-6)
    assert s.path_speed(20.0) > 10 * s.path_speed(0.0)


@pytest.mark.parametrize(
    "spiral",
    [
        ArchimedeanSpiral(0.0005, 1.5),
        ConstantSpeedSpiral(0.002, 0.004),
        ConstantSpeedSpiral(0.002, 0.004, r0=0.001),
    ],
    ids=["eq23", "const-speed", "const-speed-r0"],
)
def test_radius_grows_one_pitch_per_turn(spiral):
    # along +y (theta = 2 pi k) the track crosses at radii k * pitch
    for k in (1, 2, 5):
        r = k * spiral.pitch
        x, y = spiral.position(spiral.time_to_radius(r))
        assert x == pytest.approx(0.0, abs=1e-12)
        assert y == pytest.approx(r, rel=1e-12)


def test_constant_speed_spiral_keeps_path_speed():
    s = ConstantSpeedSpiral(pitch=0.002, speed=0.005)
    h = 1e-5
    for t in np.linspace(0.01, 30.0, 40):
        p0, p1 = np.array(s.position(t - h)), np.array(s.position(t + h))
        assert np.linalg.norm(p1 - p0) / (2 * h) == pytest.approx(0.005, rel=1e-6)
        assert s.path_speed(t) == 0.005
    assert s.radius(0.0) == 0.0


def test_constant_speed_spiral_with_start_radius():
    s = ConstantSpeedSpiral(pitch=0.001, speed=0.003, r0=0.0015)
    assert math.hypot(*s.position(0.0)) == pytest.approx(0.0015)
    assert s.radius(0.0) == pytest.approx(0.0015)
    assert s.time_to_radius(0.0015) == 0.0
    with pytest.raises(ConfigError, match="outside"):
        s.time_to_radius(0.001)


def test_theta_does_not_depend_on_call_order():
    a, b = ConstantSpeedSpiral(0.002, 0.005), ConstantSpeedSpiral(0.002, 0.005)
    ts = np.linspace(0.0, 50.0, 200)
    forward = [a.theta(t) for t in ts]
    backward = [b.theta(t) for t in ts[::-1]][::-1]
    np.testing.assert_allclose(forward, backward, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize(
    "spiral", [ArchimedeanSpiral(0.0005, 1.5), ConstantSpeedSpiral(0.002, 0.004)]
)
def test_time_to_radius_inverts_radius(spiral):
    for r in (0.0005, 0.003, 0.02):
        assert spiral.radius(spiral.time_to_radius(r)) == pytest.approx(r, rel=1e-12)


def test_max_radius_ends_the_spiral():
    s = ConstantSpeedSpiral(pitch=0.002, speed=0.005, max_radius=0.01)
    assert s.duration == pytest.approx(s.time_to_radius(0.01))
    assert s.radius(s.duration + 10.0) == pytest.approx(0.01)
    assert s.path_speed(s.duration + 1.0) == 0.0
    with pytest.raises(ConfigError):
        s.time_to_radius(0.02)


def test_check_pitch():
    check_pitch(ConstantSpeedSpiral(0.002, 0.005), capture_radius=0.002)  # pitch == capture radius
    check_pitch(ConstantSpeedSpiral(0.004, 0.005), capture_radius=0.002, safety_factor=1.0)
    with pytest.raises(SpiralPitchError) as exc:
        check_pitch(ArchimedeanSpiral(v=0.001, w=2.0), capture_radius=0.002)  # pitch 3.14 mm
    msg = str(exc.value)
    assert "pitch 3.142 mm" in msg and "capture radius 2 mm" in msg and "<= 2 mm" in msg
    with pytest.raises(ConfigError):
        check_pitch(ConstantSpeedSpiral(0.002, 0.005), capture_radius=0.0)


def test_planned_path():
    s = ConstantSpeedSpiral(0.002, 0.005)
    path = planned_path(s, 0.01, 5000)
    assert path.shape == (5000, 2)
    np.testing.assert_allclose(path[0], 0.0)
    assert np.linalg.norm(path[-1]) == pytest.approx(0.01)
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps.max() / steps.min() < 1.01  # evenly spaced along the path (chords)


def test_constructor_validation():
    with pytest.raises(ConfigError, match="pitch"):
        ConstantSpeedSpiral(0.0, 0.005)
    with pytest.raises(ConfigError, match="w"):
        ArchimedeanSpiral(0.001, -1.0)
