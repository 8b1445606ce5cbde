"""LowPass: exact first-order step response, unit DC gain, cutoff validation."""

import math

import numpy as np
import pytest

from controller.errors import ConfigError
from controller.filters import LowPass


def test_step_response_matches_first_order_at_samples():
    fc, dt = 5.0, 1e-3
    f = LowPass(fc, dt)
    tau = 1 / (2 * math.pi * fc)
    f.reset(np.zeros(6))
    u = np.array([1.0, -2.0, 3.0, 0.1, 0.0, 7.0])
    for n in range(1, 301):
        y = f(u)
        np.testing.assert_allclose(y, u * (1 - math.exp(-n * dt / tau)), rtol=1e-12, atol=1e-15)


def test_dc_gain_is_one_and_first_sample_passes_through():
    f = LowPass(20.0, 1e-3)
    u = np.array([5.0, 1.0, -3.0, 0.5, 0.2, -0.1])
    np.testing.assert_array_equal(f(u), u)  # empty filter: no start transient
    for _ in range(100):
        y = f(u)
    np.testing.assert_allclose(y, u, rtol=1e-15)
    g = LowPass(20.0, 1e-3)
    g.reset(np.zeros(6))
    for _ in range(2000):
        y = g(u)
    np.testing.assert_allclose(y, u, rtol=1e-12)


def test_gain_at_cutoff_is_minus_3_db():
    fc, dt = 2.0, 1e-3
    f = LowPass(fc, dt, size=1)
    f.reset(np.zeros(1))
    t = np.arange(0, 5.0, dt)
    y = np.array([f(np.array([math.sin(2 * math.pi * fc * ti)]))[0] for ti in t])
    amp = np.max(np.abs(y[t > 3.0]))
    assert amp == pytest.approx(1 / math.sqrt(2), rel=0.01)


def test_outputs_are_not_aliased():
    f = LowPass(10.0, 1e-3, size=2)
    y0 = f(np.array([1.0, 1.0]))
    f(np.array([0.0, 0.0]))
    np.testing.assert_array_equal(y0, [1.0, 1.0])


@pytest.mark.parametrize("fc", [0.0, -1.0, 500.0, 800.0, math.nan, math.inf])
def test_cutoff_validation_names_the_range(fc):
    with pytest.raises(ConfigError, match=r"0 < cutoff_hz < 500 Hz"):
        LowPass(fc, 1e-3)


def test_set_cutoff_validates_and_keeps_state():
    f = LowPass(10.0, 1e-3)
    f.reset(np.ones(6))
    with pytest.raises(ConfigError):
        f.set_cutoff(1000.0)
    assert f.cutoff_hz == 10.0
    f.set_cutoff(50.0)
    assert f.alpha == pytest.approx(1 - math.exp(-2 * math.pi * 50.0 * 1e-3))
    np.testing.assert_array_equal(f.value, np.ones(6))


def test_reset_size_is_checked():
    with pytest.raises(ConfigError, match="3 values"):
        LowPass(10.0, 1e-3).reset(np.zeros(3))
