"""Payload identification: mass, centre of mass, sensor bias (and gravity direction) from poses.

Model (docs/conventions.md): at pose i, with R_i = rot_base_sensor and no contact, the raw
reading is

    f_i = R_i^T w + b_f                   w = m g d: the weight in the base frame [N]
    t_i = c x (R_i^T w) + b_t             c: centre of mass in the sensor frame [m]

Least squares (identify_lstsq), two linear stages:

1. Forces. With the gravity direction d known, f_i = (R_i^T d) W + b_f is linear in the
   weight W = m g and b_f: 4 unknowns, rows [R_i^T d | I3]. With d unknown (vehicle on a sloped
   roadway), f_i = R_i^T w + b_f is linear in w and b_f: 6 unknowns, rows [R_i^T | I3];
   then m = |w| / g and d = w / |w|.
2. Torques. With f_gi = R_i^T w from stage 1, t_i = c x f_gi + b_t = -S(f_gi) c + b_t is linear
   in c and b_t: 6 unknowns, rows [-S(f_gi) | I3].

Each stage stacks its 3 N rows and solves with the columns scaled to unit norm; the condition
number of that scaled matrix (the larger of the two stages) measures how well the orientations
spread. Two poses never fix the component of c along f_g1 - f_g2, hence N >= 3; in practice use
about 12 orientations spread over the sphere of gravity directions (spread_orientations()).

Six-point (identify_six_point) is the paper's closed form, eqs. 2-3, on six axis-aligned poses
(1 z up, 2 z down, 3 x up, 4 x down, 5 y up, 6 y down; "up" = that sensor axis points against
gravity, so the weight reads -W on it):

    W  = (Fz2 - Fz1 + Fx4 - Fx3 + Fy6 - Fy5) / 6
    Lx = (Ty1 - Ty2 + Tz6 - Tz5) / (4W)
    Ly = (Tx2 - Tx1 + Tz3 - Tz4) / (4W)
    Lz = (Ty4 - Ty3 + Tx5 - Tx6) / (4W)

(the paper's G is our weight W in N). Differences cancel the bias; the biases are then the mean
residuals b_f = mean(f_i - R_i^T w), b_t = mean(t_i - c x R_i^T w).

Residuals: residual_rms_force_N = sqrt(mean_i |f_i - model_i|^2) over the poses (norm of the
3-vector per pose), likewise for torque. With per-axis noise sigma it tends to sigma * sqrt(3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from controller.errors import CalibrationError
from controller.gravity import G, PayloadParams, gravity_load, skew

MIN_POSES = 3
MIN_MASS_KG = 0.05  # below this the weight is within a few noise std of an Axia80's resolution
# scaled condition number above which the poses are called degenerate: well-spread poses give
# 1-2, poses within +-10 deg about 10, within +-1 deg about 200 (noise amplified that much)
MAX_CONDITION = 100.0
SIX_POINT_TOL_DEG = 5.0
_LEVEL = (0.0, 0.0, -1.0)

# paper's pose order: (sensor axis index, +1 = that axis points up / -1 = down, label)
SIX_POINT_POSES = (
    (2, +1, "sensor z up"),
    (2, -1, "sensor z down"),
    (0, +1, "sensor x up"),
    (0, -1, "sensor x down"),
    (1, +1, "sensor y up"),
    (1, -1, "sensor y down"),
)
_ORDER = "1 z up, 2 z down, 3 x up, 4 x down, 5 y up, 6 y down"


@dataclass(frozen=True)
class CalibrationResult:
    """Identified payload and how well the model fits the samples.

    residual_rms_force_N / residual_rms_torque_Nm: RMS over poses of the residual norm.
    method: "lstsq" or "six-point". condition_number: scaled condition number of the
    least-squares problem on these poses (for six-point too, as a measure of the poses).
    """

    params: PayloadParams
    residual_rms_force_N: float  # unit suffix, docs/conventions.md
    residual_rms_torque_Nm: float
    n_poses: int
    method: str
    condition_number: float


def _check_samples(rot_base_sensor, raw) -> tuple[np.ndarray, np.ndarray]:
    rots = np.asarray(rot_base_sensor, dtype=float)
    wrenches = np.asarray(raw, dtype=float)
    if rots.ndim != 3 or rots.shape[1:] != (3, 3):
        raise CalibrationError(f"rot_base_sensor must have shape (N, 3, 3), got {rots.shape}")
    n = rots.shape[0]
    if wrenches.shape != (n, 6):
        raise CalibrationError(
            f"raw must have shape (N, 6) = ({n}, 6) to match rot_base_sensor, got {wrenches.shape}"
        )
    for name, arr in (("rot_base_sensor", rots), ("raw", wrenches)):
        bad = ~np.isfinite(arr.reshape(n, -1)).all(axis=1)
        if bad.any():
            raise CalibrationError(
                f"{name} row {int(np.argmax(bad)) + 1} has non-finite values; all must be finite"
            )
    ortho_err = np.abs(np.einsum("nji,njk->nik", rots, rots) - np.eye(3)).max(axis=(1, 2))
    bad = (ortho_err > 1e-6) | (np.linalg.det(rots) <= 0.0)
    if bad.any():
        i = int(np.argmax(bad))
        raise CalibrationError(
            f"rot_base_sensor row {i + 1} is not a rotation matrix (max |R^T R - I| = "
            f"{ortho_err[i]:.2e}, det = {np.linalg.det(rots[i]):.4f}); need orthonormal, det +1"
        )
    if n < MIN_POSES:
        raise CalibrationError(
            f"{n} poses given; identification needs at least {MIN_POSES} (about 12 well spread "
            "orientations recommended)"
        )
    return rots, wrenches


def _scaled_lstsq(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """Least squares with unit-norm columns; returns (solution, scaled condition number)."""
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0.0] = 1.0
    As = A / scale
    s = np.linalg.svd(As, compute_uv=False)
    cond = float(s[0] / s[-1]) if s[-1] > 0.0 else float("inf")
    x = np.linalg.lstsq(As, b, rcond=None)[0] / scale
    return x, cond


def _check_condition(cond: float, stage: str, max_condition: float) -> None:
    if not cond <= max_condition:
        raise CalibrationError(
            f"poses are degenerate for the {stage}: condition number {cond:.3g} > "
            f"{max_condition:g}; spread the orientations (tilt the sensor about at least two "
            "different axes, e.g. controller.calibration.spread_orientations())"
        )


def _check_mass(mass: float) -> None:
    if not mass >= MIN_MASS_KG:
        raise CalibrationError(
            f"identified mass {mass:.4g} kg is below the minimum {MIN_MASS_KG} kg: is the tool "
            "mounted? A negative mass means the readings have the opposite sign (raw = load on "
            "the sensor, docs/conventions.md) or the gravity direction is wrong"
        )


def _gravity_dir(gravity_dir_base) -> np.ndarray:
    d = np.asarray(gravity_dir_base, dtype=float).reshape(-1)
    if d.shape != (3,) or not np.all(np.isfinite(d)) or abs(np.linalg.norm(d) - 1.0) > 1e-3:
        raise CalibrationError(f"gravity_dir_base must be a finite unit 3-vector, got {d}")
    return d / np.linalg.norm(d)


def _torque_stage(weight_sensor: np.ndarray, torques: np.ndarray) -> tuple[np.ndarray, float]:
    """Solve t_i = -S(f_gi) c + b_t for (c, b_t); weight_sensor (N, 3)."""
    n = len(weight_sensor)
    A = np.zeros((n, 3, 6))
    A[:, :, :3] = -np.array([skew(f) for f in weight_sensor])
    A[:, :, 3:] = np.eye(3)
    return _scaled_lstsq(A.reshape(3 * n, 6), torques.reshape(-1))


def _clean_readings(rots: np.ndarray, params: PayloadParams) -> np.ndarray:
    bias = np.concatenate([params.force_bias_N, params.torque_bias_Nm])
    return np.array([gravity_load(R, params) for R in rots]) + bias


def _result(rots, raw, params: PayloadParams, method: str, cond: float) -> CalibrationResult:
    model = _clean_readings(rots, params)
    res = raw - model
    return CalibrationResult(
        params=params,
        residual_rms_force_N=float(np.sqrt(np.mean(np.sum(res[:, :3] ** 2, axis=1)))),
        residual_rms_torque_Nm=float(np.sqrt(np.mean(np.sum(res[:, 3:] ** 2, axis=1)))),
        n_poses=len(rots),
        method=method,
        condition_number=cond,
    )


def _lstsq_condition(rots: np.ndarray, d: np.ndarray) -> float:
    """Scaled condition number of both stages with known direction d (unit weight)."""
    n = len(rots)
    A = np.zeros((n, 3, 4))
    A[:, :, 0] = rots.transpose(0, 2, 1) @ d
    A[:, :, 1:] = np.eye(3)
    cond_f = _scaled_lstsq(A.reshape(3 * n, 4), np.zeros(3 * n))[1]
    cond_t = _torque_stage(A[:, :, 0], np.zeros((n, 3)))[1]
    return max(cond_f, cond_t)


def identify_lstsq(
    rot_base_sensor: np.ndarray,
    raw: np.ndarray,
    *,
    estimate_gravity_dir: bool = False,
    gravity_dir_base=_LEVEL,
    max_condition: float = MAX_CONDITION,
) -> CalibrationResult:
    """Least-squares payload identification over N >= 3 contact-free poses.

    rot_base_sensor: (N, 3, 3) sensor orientations in the base frame. raw: (N, 6) raw readings
    [N, N*m]. estimate_gravity_dir: also estimate the gravity direction in the base frame
    (otherwise gravity_dir_base is taken as known). max_condition: largest scaled condition
    number accepted for either stage. Raises CalibrationError.
    """
    rots, raw = _check_samples(rot_base_sensor, raw)
    n = len(rots)
    rots_t = rots.transpose(0, 2, 1)  # R_i^T
    forces = raw[:, :3].reshape(-1)
    if estimate_gravity_dir:
        A = np.concatenate([rots_t, np.broadcast_to(np.eye(3), (n, 3, 3))], axis=2)
        x, cond_f = _scaled_lstsq(A.reshape(3 * n, 6), forces)
        _check_condition(cond_f, "force fit (weight and gravity direction)", max_condition)
        weight = float(np.linalg.norm(x[:3]))
        mass = weight / G
        _check_mass(mass)
        d = x[:3] / weight
    else:
        d = _gravity_dir(gravity_dir_base)
        A = np.zeros((n, 3, 4))
        A[:, :, 0] = rots_t @ d
        A[:, :, 1:] = np.eye(3)
        x, cond_f = _scaled_lstsq(A.reshape(3 * n, 4), forces)
        _check_condition(cond_f, "force fit (weight)", max_condition)
        mass = float(x[0]) / G
        _check_mass(mass)
        weight = float(x[0])
    bias_f = x[-3:]
    y, cond_t = _torque_stage(rots_t @ (weight * d), raw[:, 3:])
    _check_condition(cond_t, "torque fit (centre of mass)", max_condition)
    params = PayloadParams(mass, y[:3], bias_f, y[3:], d)
    return _result(rots, raw, params, "lstsq", max(cond_f, cond_t))


def _check_six_poses(rots: np.ndarray, d: np.ndarray, tol_deg: float) -> None:
    for i, (axis, up, label) in enumerate(SIX_POINT_POSES):
        expected = -up * d  # "up" points against gravity
        cos = float(np.clip(rots[i][:, axis] @ expected, -1.0, 1.0))
        angle = np.degrees(np.arccos(cos))
        if angle > tol_deg:
            raise CalibrationError(
                f"row {i + 1}: expected pose {i + 1} ({label}), but that axis is {angle:.1f} deg "
                f"from {'up' if up > 0 else 'down'} (tolerance {tol_deg} deg); six-point rows "
                f"must be in the paper's order: {_ORDER}"
            )


def identify_six_point(
    rot_base_sensor: np.ndarray,
    raw: np.ndarray,
    *,
    gravity_dir_base=_LEVEL,
    tol_deg: float = SIX_POINT_TOL_DEG,
) -> CalibrationResult:
    """The paper's six-point closed form (eqs. 2-3), biases as mean residuals.

    rot_base_sensor: (6, 3, 3) in the order 1 z up, 2 z down, 3 x up, 4 x down, 5 y up, 6 y down,
    each within tol_deg [deg] of its pose. raw: (6, 6) raw readings [N, N*m].
    """
    rots, raw = _check_samples(rot_base_sensor, raw)
    if len(rots) != 6:
        raise CalibrationError(
            f"six-point needs exactly 6 poses ({_ORDER}), got {len(rots)}; "
            "use the least-squares method for any N >= 3"
        )
    d = _gravity_dir(gravity_dir_base)
    _check_six_poses(rots, d, tol_deg)
    F, T = raw[:, :3], raw[:, 3:]
    weight = (F[1, 2] - F[0, 2] + F[3, 0] - F[2, 0] + F[5, 1] - F[4, 1]) / 6.0
    _check_mass(weight / G)
    com = np.array(
        [
            T[0, 1] - T[1, 1] + T[5, 2] - T[4, 2],
            T[1, 0] - T[0, 0] + T[2, 2] - T[3, 2],
            T[3, 1] - T[2, 1] + T[4, 0] - T[5, 0],
        ]
    ) / (4.0 * weight)
    weight_sensor = rots.transpose(0, 2, 1) @ (weight * d)
    bias_f = np.mean(F - weight_sensor, axis=0)
    bias_t = np.mean(T - np.cross(com, weight_sensor), axis=0)
    params = PayloadParams(weight / G, com, bias_f, bias_t, d)
    return _result(rots, raw, params, "six-point", _lstsq_condition(rots, d))


def synthetic_samples(
    rot_base_sensor: np.ndarray,
    params: PayloadParams,
    noise_force_N: float,
    noise_torque_Nm: float,
    rng: np.random.Generator | None,
) -> np.ndarray:
    """Contact-free raw readings (N, 6) at the given poses, with Gaussian noise of std [N, N*m].

    rng may be None when both noise levels are 0.
    """
    clean = _clean_readings(np.asarray(rot_base_sensor, dtype=float), params)
    if noise_force_N == 0.0 and noise_torque_Nm == 0.0:
        return clean
    if rng is None:
        raise ValueError("synthetic_samples: noise requested but rng is None")
    noise = rng.normal(size=clean.shape) * np.repeat([noise_force_N, noise_torque_Nm], 3)
    return clean + noise


def _aligning_rotation(u_sensor: np.ndarray, d: np.ndarray, yaw: float) -> np.ndarray:
    """R with R^T d = u_sensor, turned by yaw [rad] about the gravity axis."""
    align = pin.Quaternion.FromTwoVectors(u_sensor, d).toRotationMatrix()  # align @ u = d
    return pin.exp3(yaw * d) @ align


def spread_orientations(n: int, rng: np.random.Generator, gravity_dir_base=_LEVEL) -> np.ndarray:
    """n rotations (n, 3, 3) whose gravity directions in the sensor frame cover the sphere evenly.

    A Fibonacci lattice of n directions, turned by a random rotation, each with a random yaw about
    gravity. Not checked for reachability by the arm.
    """
    d = _gravity_dir(gravity_dir_base)
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = k * np.pi * (3.0 - np.sqrt(5.0))
    r = np.sqrt(1.0 - z**2)
    lattice = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    q = rng.normal(size=4)
    turn = pin.Quaternion(*(q / np.linalg.norm(q))).toRotationMatrix()
    yaws = rng.uniform(-np.pi, np.pi, size=n)
    return np.array(
        [_aligning_rotation(turn @ u, d, a) for u, a in zip(lattice, yaws, strict=True)]
    )


def six_point_orientations(
    rng: np.random.Generator | None = None, gravity_dir_base=_LEVEL
) -> np.ndarray:
    """The six poses (6, 3, 3) of identify_six_point in the paper's order, random yaw if rng."""
    d = _gravity_dir(gravity_dir_base)
    yaws = rng.uniform(-np.pi, np.pi, size=6) if rng is not None else np.zeros(6)
    rots = []
    for (axis, up, _), yaw in zip(SIX_POINT_POSES, yaws, strict=True):
        u = np.zeros(3)
        u[axis] = -float(up)  # gravity in the sensor frame: along -axis when the axis points up
        rots.append(_aligning_rotation(u, d, yaw))
    return np.array(rots)
