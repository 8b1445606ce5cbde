"""Damped least squares: exact far from singularities, bounded at one; the step limit."""

from __future__ import annotations

import numpy as np

from controller.dls import SIGMA_SINGULAR, dls, limit_step


def test_far_from_singularities_it_is_the_least_squares_solution():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 6)) + 3.0 * np.eye(6)
    err = rng.normal(size=6)
    np.testing.assert_allclose(dls(A, err, 1e-14), np.linalg.solve(A, err), rtol=1e-8)


def test_at_a_singularity_the_damping_grows_and_the_step_stays_bounded():
    A = np.diag([1.0, 1.0, 1.0, 1.0, 1.0, 0.0])  # joint 6 does nothing
    err = np.ones(6)
    dq = dls(A, err, 1e-6)
    assert np.all(np.isfinite(dq)) and dq[5] == 0.0
    # the singular direction would need an infinite step; the damped one is small
    A[5, 5] = 1e-3
    assert abs(dls(A, err, 1e-6)[5]) < 1e-3 / SIGMA_SINGULAR**2


def test_the_step_limit_keeps_the_direction():
    dq = np.array([0.1, -0.4, 0.0, 0.2, 0.0, 0.0])
    out = limit_step(dq, 0.1)
    assert np.abs(out).max() == 0.1
    np.testing.assert_allclose(out / np.linalg.norm(out), dq / np.linalg.norm(dq))
    assert limit_step(dq, 1.0) is dq  # within the limit: unchanged
