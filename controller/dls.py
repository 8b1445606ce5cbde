"""Damped least squares for the IK step: dq from a task error through a Jacobian, with the
damping raised near singularities, and the per-cycle step limit."""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

SIGMA_SINGULAR = 0.05  # smallest singular value [m/rad or rad/rad] below which damping grows
DAMPING_SINGULAR = 0.05**2  # damping added at an exact singularity [same unit as sigma^2]
_EYE6 = np.eye(6)


def dls(A: np.ndarray, err: np.ndarray, damping: float) -> np.ndarray:
    """Damped least squares dq = A^T (A A^T + lambda^2 I)^-1 err, lambda^2 growing near
    singularities (Maciejewski & Klein): + DAMPING_SINGULAR * (1 - (sigma_min/SIGMA_SINGULAR)^2).

    Fast path: one Cholesky solve with the base damping. Every Cholesky pivot^2 is >= the
    smallest eigenvalue of A A^T + lambda^2 I, and a pivot goes to zero at a singularity, so
    the (costlier) eigenvalue is computed only when a pivot^2 falls below SIGMA_SINGULAR^2.
    """
    AAt = A @ A.T
    n = len(AAt)
    eye = _EYE6 if n == 6 else np.eye(n)
    c, x, info = lapack.dposv(AAt + damping * eye, err)
    if info == 0 and np.diagonal(c).min() ** 2 >= SIGMA_SINGULAR**2:
        return A.T @ x
    sigma2_min = lapack.dsyev(AAt, compute_v=0)[0][0]
    lam2 = damping
    if sigma2_min < SIGMA_SINGULAR**2:
        lam2 += DAMPING_SINGULAR * (1.0 - max(sigma2_min, 0.0) / SIGMA_SINGULAR**2)
    _, x, info = lapack.dposv(AAt + lam2 * eye, err)
    if info != 0:  # only with NaN in A: no step rather than garbage
        return np.zeros(A.shape[1])
    return A.T @ x


def limit_step(dq: np.ndarray, max_step: float) -> np.ndarray:
    """dq scaled down (direction kept) so that no joint moves more than max_step [rad]."""
    largest = np.abs(dq).max()
    return dq * (max_step / largest) if largest > max_step else dq
