"""Gravity and bias compensation of the wrist F/T reading (paper eqs. 4-12, plus the sensor bias).

Sign conventions are those of docs/conventions.md:

- the raw reading is the load on the sensor; with no contact it is
  ``f = R^T (m g d) + b_f`` and ``t = c x (R^T m g d) + b_t``, with ``R = rot_base_sensor``,
  ``d`` the unit gravity direction in the base frame ((0, 0, -1) on level ground), ``c`` the
  centre of mass of sensor + tool in the sensor frame;
- every other wrench is the wrench the tool applies to the environment:
  ``wrench = -(raw - bias - gravity_load)``.

This fixes the paper's sign ambiguity (section 2.1 vs eq. 7): the weight is ``m g d`` in the
base frame and the sensor reports it as is.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from controller.errors import ConfigError

G = 9.80665  # standard gravity [m/s^2]

_LEVEL_GRAVITY_DIR = (0.0, 0.0, -1.0)


def _vector3(name: str, value) -> np.ndarray:
    arr = np.array(value, dtype=float).reshape(-1)
    if arr.shape != (3,):
        raise ConfigError(f"{name} must have 3 components, got {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be finite, got {arr.tolist()}")
    arr.flags.writeable = False
    return arr


def skew(v: np.ndarray) -> np.ndarray:
    """S(v) with S(v) @ u = v x u (the paper's eq. 10, typos fixed)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@dataclass(frozen=True, eq=False)
class PayloadParams:
    """What hangs on the sensor (sensor + tool as one body) and the sensor's zero offset.

    mass_kg: mass of everything beyond the sensor's measurement origin [kg], >= 0.
    com_m: centre of mass in the sensor frame [m].
    force_bias_N: reading with no load [N], sensor frame.
    torque_bias_Nm: reading with no load [N*m], sensor frame.
    gravity_dir_base: unit gravity direction in the base frame; (0, 0, -1) when the vehicle
        stands level. Accepted within 1e-3 of unit norm, stored normalised.
    """

    mass_kg: float
    com_m: np.ndarray
    force_bias_N: np.ndarray  # unit suffix, docs/conventions.md
    torque_bias_Nm: np.ndarray
    gravity_dir_base: np.ndarray = field(default=_LEVEL_GRAVITY_DIR)  # type: ignore[arg-type]  # __post_init__ makes it an array
    # Derived: the weight m g d in the base frame [N] (what the simulator's sensor model and
    # compensation_map use); for compensate() also [I; S(c)] and the bias [f; t].
    weight_base: np.ndarray = field(init=False, repr=False)
    _load_matrix: np.ndarray = field(init=False, repr=False)
    _bias: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        mass = float(self.mass_kg)
        if not np.isfinite(mass) or mass < 0.0:
            raise ConfigError(f"mass_kg must be finite and >= 0 kg, got {self.mass_kg}")
        com = _vector3("com_m", self.com_m)
        bias_f = _vector3("force_bias_N", self.force_bias_N)
        bias_t = _vector3("torque_bias_Nm", self.torque_bias_Nm)
        direction = _vector3("gravity_dir_base", self.gravity_dir_base)
        norm = float(np.linalg.norm(direction))
        if abs(norm - 1.0) > 1e-3:
            raise ConfigError(
                "gravity_dir_base must be a unit vector (norm within 1e-3 of 1), "
                f"got norm {norm:.6g}"
            )
        direction = direction / norm
        direction.flags.writeable = False
        load_matrix = np.vstack([np.eye(3), skew(com)])
        bias = np.concatenate([bias_f, bias_t])
        for arr in (load_matrix, bias):
            arr.flags.writeable = False
        values = {
            "mass_kg": mass,
            "com_m": com,
            "force_bias_N": bias_f,
            "torque_bias_Nm": bias_t,
            "gravity_dir_base": direction,
            "weight_base": mass * G * direction,
            "_load_matrix": load_matrix,
            "_bias": bias,
        }
        for name, value in values.items():
            object.__setattr__(self, name, value)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, PayloadParams):
            return NotImplemented
        return self.mass_kg == other.mass_kg and all(
            np.array_equal(getattr(self, n), getattr(other, n))
            for n in ("com_m", "force_bias_N", "torque_bias_Nm", "gravity_dir_base")
        )

    __hash__ = None  # type: ignore[assignment]  # holds arrays

    def to_dict(self) -> dict:
        """Plain JSON-ready dict (lists of floats)."""
        return {
            "mass_kg": self.mass_kg,
            "com_m": self.com_m.tolist(),
            "force_bias_N": self.force_bias_N.tolist(),
            "torque_bias_Nm": self.torque_bias_Nm.tolist(),
            "gravity_dir_base": self.gravity_dir_base.tolist(),
        }


def gravity_load(rot_base_sensor: np.ndarray, params: PayloadParams) -> np.ndarray:
    """Wrench the payload's weight puts on the sensor, raw-reading convention, no bias.

    rot_base_sensor: (3, 3) orientation of the sensor frame in the base frame.
    Returns (6,) [f; c x f] with f = R^T (m g d) [N] and the torque about the sensor origin [N*m].
    """
    force_sensor = params.weight_base @ rot_base_sensor  # = R^T w, in sensor frame
    return params._load_matrix @ force_sensor


def compensate(raw: np.ndarray, rot_base_sensor: np.ndarray, params: PayloadParams) -> np.ndarray:
    """Wrench the tool applies to the environment, sensor frame and origin: -(raw - bias - load).

    raw: (6,) raw reading [N, N*m]. rot_base_sensor: (3, 3). Called every control cycle: no
    validation beyond numpy's own, three small allocations (about 2 us on a desktop CPU, see
    bench/bench_calibration.py).
    """
    wrench = params._load_matrix @ (params.weight_base @ rot_base_sensor)
    wrench += params._bias
    wrench -= raw
    return wrench


def compensation_map(params: PayloadParams, sMt: pin.SE3) -> tuple[np.ndarray, np.ndarray]:
    """compensate() followed by transform_wrench(., sMt) as one linear map, for the hot path.

    compensate() is linear in u = [R^T w; raw; 1] (10,), with w = m g d the weight in the base
    frame and R = rot_base_sensor. With T the (6, 6) sensor-to-tool wrench transform,

        wrench_tool = A @ u,    A = [T [I; S(c)], -T, T bias]   (6, 10),

    the wrench the tool applies, tool frame and origin. Returns (A, w); the caller fills u with
    ``w @ R`` (= R^T w), the raw reading and a 1, so a cycle costs one (6, 10) product.
    sMt: pose of the tool in the sensor frame (``Kinematics.sensor_M_tool()``).
    """
    T = sMt.inverse().toDualActionMatrix()  # sensor-frame wrench -> tool frame
    A = np.hstack((T @ params._load_matrix, -T, (T @ params._bias)[:, None]))
    return A, params.weight_base


def transform_wrench(wrench_a: np.ndarray, aMb: pin.SE3) -> np.ndarray:
    """Express a wrench given in frame a (torque about a's origin) in frame b, about b's origin.

    aMb is the pose of b in a (Pinocchio naming). Uses ``aMb.actInv(Force)``, which is
    ``f_b = R^T f_a`` and ``t_b = R^T (t_a - p x f_a)`` with (R, p) = aMb. Typical call:
    ``wrench_tool = transform_wrench(wrench_sensor, kinematics.sensor_M_tool())``.
    """
    return aMb.actInv(pin.Force(np.asarray(wrench_a, dtype=float))).vector
