"""Kinematics: forward kinematics, Jacobians and damped-least-squares IK on Pinocchio.

One `Kinematics` object owns the Pinocchio `model` and `data` of one arm and answers every
kinematic query. Poses follow docs/conventions.md: `oMframe` is the pose of `frame` in the base
frame `o`, Jacobians map joint velocities [rad/s] to twists `[v; w]` in [m/s; rad/s].
"""

from __future__ import annotations

import operator
import tomllib
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike
from scipy.linalg import lapack

from controller.dls import SIGMA_SINGULAR, dls, limit_step
from controller.errors import ConfigError, FrameNotFoundError, IKError


class Kinematics:
    """Kinematics of one serial arm loaded from a URDF.

    urdf_path: the robot's URDF. Frame names are parameters so any URDF works; they must be
    link names. `sensor_frame` and `tool_frame` must sit on the same (last) moving body.
    """

    def __init__(
        self,
        urdf_path: str | Path,
        *,
        base_frame: str = "base_link",
        flange_frame: str = "flange",
        sensor_frame: str = "ft_sensor",
        tool_frame: str = "bolt_tip",
    ) -> None:
        self.urdf_path = Path(urdf_path)
        self.model = pin.buildModelFromUrdf(str(self.urdf_path))
        self.data = self.model.createData()
        model = self.model
        if model.nq != model.nv:
            raise ConfigError(
                f"{self.urdf_path}: nq={model.nq} != nv={model.nv}; only revolute and "
                "prismatic joints with limits are supported (no continuous or floating joints)"
            )
        self.nq: int = model.nq
        self.joint_names: list[str] = list(model.names)[1:]
        self.lower: np.ndarray = model.lowerPositionLimit.copy()
        self.upper: np.ndarray = model.upperPositionLimit.copy()
        self.velocity_limit: np.ndarray = model.velocityLimit.copy()
        self.effort_limit: np.ndarray = model.effortLimit.copy()
        self._lo, self._hi = self.lower.tolist(), self.upper.tolist()
        self._frame_ids = {
            f.name: i for i, f in enumerate(model.frames) if f.type == pin.FrameType.BODY
        }
        self.frames: list[str] = list(self._frame_ids)
        self.base_frame, self.flange_frame = base_frame, flange_frame
        self.sensor_frame, self.tool_frame = sensor_frame, tool_frame
        for name in (base_frame, flange_frame, sensor_frame, tool_frame):
            self.frame_id(name)
        self._setup_base()
        self._setup_tool()
        # (q.tobytes(), tool_state(q)) of the last tool_state call
        self._tool_state_cache: tuple[bytes, tuple[pin.SE3, pin.SE3, np.ndarray]] | None = None
        self.q_home: np.ndarray | None = None
        self.calibration_poses: np.ndarray = np.zeros((0, self.nq))

    @classmethod
    def from_robot_dir(cls, path: str | Path, **frames: str) -> Kinematics:
        """Load `<path>/robot.urdf` and, if present, `<path>/home.toml`.

        home.toml holds `q_home = [...]` [rad] and `calibration_poses = [[...], ...]` [rad].
        """
        path = Path(path)
        kin = cls(path / "robot.urdf", **frames)
        home_file = path / "home.toml"
        if home_file.exists():
            home = tomllib.loads(home_file.read_text())
            if "q_home" in home:
                kin.q_home = kin._checked_q(home["q_home"], f"{home_file}: q_home")
            poses = home.get("calibration_poses", [])
            kin.calibration_poses = np.array(
                [
                    kin._checked_q(p, f"{home_file}: calibration_poses[{i}]")
                    for i, p in enumerate(poses)
                ]
            ).reshape(-1, kin.nq)
        return kin

    # ---- frames and poses -------------------------------------------------------------------
    def frame_id(self, frame: str) -> int:
        """Pinocchio frame index of a link name; raises FrameNotFoundError listing the frames."""
        try:
            return self._frame_ids[frame]
        except KeyError:
            raise FrameNotFoundError(
                f"frame {frame!r} not found; frames are: {', '.join(self.frames)}"
            ) from None

    def frame_pose(self, q: ArrayLike, frame: str) -> pin.SE3:
        """oMframe: pose of `frame` in the base frame at joint positions q [rad]."""
        fid = self.frame_id(frame)
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self._oMf(fid)

    def jacobian(
        self, q: ArrayLike, frame: str, reference: pin.ReferenceFrame = pin.LOCAL_WORLD_ALIGNED
    ) -> np.ndarray:
        """(6, nq) Jacobian of `frame`: twist [v; w] = J @ dq.

        reference: pin.LOCAL_WORLD_ALIGNED (default) gives the velocity of the frame's origin and
        the angular velocity, both in base-frame axes; pin.LOCAL gives both in the frame's own
        axes; pin.WORLD gives the spatial twist in the base frame (velocity of the point at the
        base origin).
        """
        fid = self.frame_id(frame)
        J = self._forward(np.asarray(q, dtype=float), fid)
        if reference == pin.LOCAL:
            return J
        oMf = self._oMf(fid)
        if reference == pin.LOCAL_WORLD_ALIGNED:
            R = oMf.rotation
            return np.vstack((R @ J[:3], R @ J[3:]))
        if reference == pin.WORLD:
            return oMf.toActionMatrix() @ J
        raise ValueError(
            f"reference must be pin.LOCAL, pin.LOCAL_WORLD_ALIGNED or pin.WORLD, got {reference!r}"
        )

    def tool_state(self, q: np.ndarray) -> tuple[pin.SE3, pin.SE3, np.ndarray]:
        """Hot path, one forward pass: (oMtool, oMsensor, J_tool) with J_tool in LOCAL (tool axes).

        q: joint positions [rad], a float64 array of shape (nq,).

        The last result is kept: a second call with the same q (bit for bit) returns the same
        objects without a forward pass (in lockstep the simulator and the controller both ask
        for the same q each cycle). Callers must not modify the returned poses or Jacobian.
        """
        key = q.tobytes()
        cache = self._tool_state_cache
        if cache is not None and cache[0] == key:
            return cache[1]
        J = self._forward(q, self._tool_id)
        # data.oMi[joint] * placement, computed and returned (a copy) by one Pinocchio call
        oMtool = pin.updateFramePlacement(self.model, self.data, self._tool_id)
        oMsensor = pin.updateFramePlacement(self.model, self.data, self._sensor_id)
        if not self._base_is_universe:
            oMtool, oMsensor = self._baseMo * oMtool, self._baseMo * oMsensor
        state = (oMtool, oMsensor, J)
        self._tool_state_cache = (key, state)
        return state

    def clear_cache(self) -> None:
        """Forget the cached tool_state: the next call runs the forward pass (benchmarks)."""
        self._tool_state_cache = None

    def sensor_M_tool(self) -> pin.SE3:
        """Fixed pose of the tool frame in the sensor frame."""
        return self._jMsensor.actInv(self._jMtool)

    # ---- joint space helpers ----------------------------------------------------------------
    def joint_limits_margin(self, q: ArrayLike) -> np.ndarray:
        """Per joint, distance [rad] to the nearest position limit; negative outside the limits."""
        q = np.asarray(q, dtype=float)
        return np.minimum(q - self.lower, self.upper - q)

    def within_limits(self, q: ArrayLike, tol: float = 1e-9) -> bool:
        """True when every joint is inside its limits (tol [rad] of slack)."""
        return bool(np.all(self.joint_limits_margin(q) >= -tol))

    def clamp(self, q: ArrayLike) -> np.ndarray:
        """q clipped into the joint limits."""
        return np.clip(np.asarray(q, dtype=float), self.lower, self.upper)

    def manipulability(self, q: ArrayLike, frame: str | None = None) -> float:
        """Yoshikawa's manipulability sqrt(det(J J^T)) of the LOCAL Jacobian (m and rad mixed)."""
        J = self.jacobian(q, frame or self.tool_frame, pin.LOCAL)
        return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))

    def min_singular_value(self, q: ArrayLike, frame: str | None = None) -> float:
        """Smallest singular value of the LOCAL Jacobian (0 at a singularity)."""
        J = self.jacobian(q, frame or self.tool_frame, pin.LOCAL)
        return float(np.linalg.svd(J, compute_uv=False)[-1])

    # ---- inverse kinematics -----------------------------------------------------------------
    def ik_step(
        self,
        q: np.ndarray,
        oMtarget: pin.SE3,
        frame: str | None = None,
        damping: float = 1e-3,
        max_step: float = 0.05,
    ) -> np.ndarray:
        """One damped-least-squares step from q [rad] towards oMtarget; the result is in limits.

        damping: lambda^2 added to the diagonal of A A^T (A = error Jacobian); it grows by up to
        DAMPING_SINGULAR as the smallest singular value of A drops below SIGMA_SINGULAR.
        max_step: largest joint change [rad]; the whole step is scaled down to honour it.
        """
        fid = self._tool_id if frame is None else self.frame_id(frame)
        return self._ik_step(np.asarray(q, dtype=float), oMtarget, fid, damping, max_step)[0]

    def solve_ik(
        self,
        oMtarget: pin.SE3,
        q0: ArrayLike,
        frame: str | None = None,
        tol: float = 1e-6,
        max_iter: int = 200,
        *,
        damping: float = 1e-6,
        max_step: float = 0.3,
    ) -> np.ndarray:
        """Joint positions [rad] inside the limits that put `frame` at oMtarget, starting at q0.

        tol: norm of the LOCAL error log6(oMframe^-1 * oMtarget) ([m] and [rad] mixed).
        Raises IKError with the residual, the iterations and the joints stopped at a limit.
        """
        name = frame or self.tool_frame
        fid = self.frame_id(name)
        q = self.clamp(q0)
        at_limit = np.zeros(self.nq, dtype=bool)
        for _ in range(max_iter):
            q_next, err, at_limit = self._ik_step(q, oMtarget, fid, damping, max_step)
            if np.linalg.norm(err) < tol:
                return q
            q = q_next
        err = self._error(q, oMtarget, fid)
        if np.linalg.norm(err) < tol:
            return q
        raise IKError(self._ik_failure(name, err, max_iter, tol, q, at_limit))

    # ---- internals --------------------------------------------------------------------------
    def _setup_base(self) -> None:
        base = self.model.frames[self.frame_id(self.base_frame)]
        if base.parentJoint != 0:
            raise ConfigError(f"base frame {self.base_frame!r} must be fixed to the world")
        self._baseMo = base.placement.inverse()
        self._base_is_universe = bool(base.placement.isIdentity())

    def _setup_tool(self) -> None:
        frames = self.model.frames
        self._tool_id = self.frame_id(self.tool_frame)
        tool = frames[self._tool_id]
        self._sensor_id = self.frame_id(self.sensor_frame)
        sensor = frames[self._sensor_id]
        if tool.parentJoint != sensor.parentJoint:
            raise ConfigError(
                f"tool frame {self.tool_frame!r} and sensor frame {self.sensor_frame!r} "
                "must be on the same moving body"
            )
        self._jMtool = pin.SE3(tool.placement)
        self._jMsensor = pin.SE3(sensor.placement)

    def _forward(self, q: np.ndarray, fid: int) -> np.ndarray:
        """One forward pass: joint placements data.oMi and the LOCAL Jacobian of frame fid.

        Not pin.computeFrameJacobian: it leaves data.oMi stale (checked on Pinocchio 4.1), so the
        placements read after it would belong to the previous q.
        """
        pin.computeJointJacobians(self.model, self.data, q)
        return pin.getFrameJacobian(self.model, self.data, fid, pin.LOCAL)

    def _oMf(self, fid: int) -> pin.SE3:
        """Pose of frame fid in the base frame from data.oMi (forward kinematics already run)."""
        oMf = pin.updateFramePlacement(self.model, self.data, fid)  # data.oMi[parent] * placement
        return oMf if self._base_is_universe else self._baseMo * oMf

    def _error(self, q: np.ndarray, oMtarget: pin.SE3, fid: int) -> np.ndarray:
        pin.forwardKinematics(self.model, self.data, q)
        return pin.log6(self._oMf(fid).actInv(oMtarget)).vector  # in the frame (LOCAL)

    def _ik_step(
        self, q: np.ndarray, oMtarget: pin.SE3, fid: int, damping: float, max_step: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Returns (q_next, error before the step, joints clipped at a limit)."""
        J = self._forward(q, fid)
        fMtarget = self._oMf(fid).actInv(oMtarget)
        err = pin.log6(fMtarget).vector  # in the frame (LOCAL)
        # err(q + dq) ~ err - Jlog6(targetMf) J dq: A maps dq to the decrease of err
        A = pin.Jlog6(fMtarget.inverse()) @ J
        return (*self._limited_step(q, A, err, damping, max_step),)

    def ik_step_from(
        self,
        q: np.ndarray,
        oMframe: pin.SE3,
        J_local: np.ndarray,
        oMtarget: pin.SE3,
        damping: float = 1e-3,
        max_step: float = 0.05,
    ) -> np.ndarray:
        """Hot-path ik_step reusing this cycle's forward pass (tool_state): no second FK.

        oMframe, J_local: the frame's pose and LOCAL Jacobian at q. The error Jacobian is taken as
        J_local (Jlog6 ~ identity): exact to first order in the per-cycle error, which is a
        fraction of a millimetre, and the next cycle starts again from the measured q.
        """
        err = pin.log6(oMframe.actInv(oMtarget)).vector  # in the frame (LOCAL)
        n = self.nq
        if J_local.shape[0] == n:  # square: try the exact Newton step first
            lu, _, dq, info = lapack.dgesv(J_local, err)
            # an LU pivot of J goes to zero at a singularity: then use damped least squares
            if info == 0 and min(map(abs, lu.diagonal().tolist())) > SIGMA_SINGULAR:
                largest = max(map(abs, dq.tolist()))
                if largest > max_step:
                    dq *= max_step / largest
                q_next = q + dq
                if _within(q_next.tolist(), self._lo, self._hi):
                    return q_next
        return self._limited_step(q, J_local, err, damping, max_step)[0]

    def _limited_step(
        self, q: np.ndarray, A: np.ndarray, err: np.ndarray, damping: float, max_step: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """DLS step on err through A, inside the joint limits: (q_next, err, clipped)."""
        dq = dls(A, err, damping)
        q_free = q + limit_step(dq, max_step)
        q_next = np.minimum(np.maximum(q_free, self.lower), self.upper)
        clipped = q_next != q_free
        if clipped.any():
            # hold the joints that hit a limit there and let the others make up for them
            step_held = q_next[clipped] - q[clipped]
            A_free = A.copy()
            A_free[:, clipped] = 0.0
            dq = dls(A_free, err - A[:, clipped] @ step_held, damping)
            dq[clipped] = 0.0
            q_next = q + limit_step(dq, max_step)
            q_next[clipped] += step_held
            q_next = np.minimum(np.maximum(q_next, self.lower), self.upper)
        return q_next, err, clipped

    def _ik_failure(
        self,
        name: str,
        err: np.ndarray,
        iters: int,
        tol: float,
        q: np.ndarray,
        at_limit: np.ndarray,
    ) -> str:
        limited = []
        for i in np.flatnonzero(at_limit | (self.joint_limits_margin(q) < 1e-6)):
            side = "lower" if q[i] - self.lower[i] < self.upper[i] - q[i] else "upper"
            value = self.lower[i] if side == "lower" else self.upper[i]
            limited.append(f"{self.joint_names[i]} ({side} limit {value:+.3f} rad)")
        residual_mm = 1e3 * np.linalg.norm(err[:3])
        residual_deg = np.degrees(np.linalg.norm(err[3:]))
        return (
            f"IK for frame {name!r} did not converge in {iters} iterations: residual "
            f"{residual_mm:.3f} mm, {residual_deg:.3f} deg "
            f"(|err| = {np.linalg.norm(err):.2e}, tol {tol:.1e}); "
            + (f"joints at a limit: {', '.join(limited)}" if limited else "no joint at a limit")
        )

    def _checked_q(self, values: ArrayLike, what: str) -> np.ndarray:
        q = np.asarray(values, dtype=float)
        if q.shape != (self.nq,):
            raise ConfigError(f"{what}: expected {self.nq} joint positions, got shape {q.shape}")
        if not self.within_limits(q):
            bad = [
                j
                for j, m in zip(self.joint_names, self.joint_limits_margin(q), strict=True)
                if m < 0
            ]
            raise ConfigError(f"{what}: outside the joint limits of {', '.join(bad)}")
        return q


def _within(values: list[float], lower: list[float], upper: list[float]) -> bool:
    """lower <= values <= upper for every joint (plain floats: cheaper than numpy here)."""
    return all(map(operator.le, lower, values)) and all(map(operator.le, values, upper))
