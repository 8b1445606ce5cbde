"""The geometry of a recorded run for the MCAP's 3D topics: frame transforms (/tf) by forward
kinematics, the task frame, and the spiral lines (/spiral).

Frames (docs/conventions.md, docs/mcap.md): every URDF link under the base link, named as in
the URDF so that Foxglove's URDF layer places the arm; the chain base -> flange -> sensor ->
tool frame (bolt tip) -> `tool`; `hole` (the configured hole) and `task` (the plane the spiral
runs in, frozen at contact) under the base.

The task frame is not in the telemetry CSV: it is fitted to it (task_frame). After contact
every row has the tip both in the base frame (x, y, z) and in the task frame (spiral_x,
spiral_y, axial), so p_base = oMtask * p_task over those rows gives oMtask (Kabsch: the
rotation and origin that fit them best in least squares; exact up to the CSV's rounding)."""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from controller.assembly.search import make_spiral
from controller.config import ControllerConfig, RobotConfig, SearchConfig
from controller.kinematics import Kinematics
from controller.spiral import ConstantSpeedSpiral, planned_path
from controller.task import hole_frame

from ..rig import load_kinematics
from ..settings import AppConfig
from .recorded import Telemetry

MIN_SPREAD_M = 1e-4  # the task rows must spread this much (RMS) in two directions to fit a frame


@functools.lru_cache(maxsize=4)
def _kinematics(robot_json: str) -> Kinematics:
    robot = RobotConfig.model_validate_json(robot_json)
    return load_kinematics(AppConfig(controller=ControllerConfig(robot=robot)))


def kinematics_for(app: AppConfig) -> Kinematics:
    """The arm of `app`, loaded once per robot. Only its model is used here (read-only): every
    user makes its own Pinocchio data, so threads may share it."""
    return _kinematics(app.controller.robot.model_dump_json())


@dataclass(frozen=True)
class Pose:
    translation: list[float]  # [m]
    rotation: list[float]  # quaternion x, y, z, w (Foxglove's field order)


def pose(M: pin.SE3) -> Pose:
    return Pose(M.translation.tolist(), pin.Quaternion(M.rotation).coeffs().tolist())


class ArmFrames:
    """(parent, child, pose) of every frame the arm moves, at joint positions q."""

    def __init__(self, kin: Kinematics):
        self.kin = kin
        self.data = kin.model.createData()  # ours: never the controller's
        model = kin.model
        base = kin.base_frame
        self._base_id = model.getFrameId(base)
        chain = [base, kin.flange_frame, kin.sensor_frame, kin.tool_frame]
        parent = {child: par for par, child in itertools.pairwise(chain)}
        self.edges = [(parent.get(f, base), f, model.getFrameId(f)) for f in kin.frames]
        self.edges = [e for e in self.edges if e[1] != base]
        self._ids = {base: self._base_id} | {f: fid for _, f, fid in self.edges}
        self.tool_alias = kin.tool_frame != "tool"  # `tool` (conventions) = the URDF tool frame

    def transforms(self, q: np.ndarray) -> list[tuple[str, str, Pose]]:
        model, data = self.kin.model, self.data
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        oMf = data.oMf
        out = []
        for par, child, fid in self.edges:
            pMc = oMf[self._ids[par]].actInv(oMf[fid])
            out.append((par, child, pose(pMc)))
        if self.tool_alias:
            out.append((self.kin.tool_frame, "tool", Pose([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])))
        return out


def task_frame(tel: Telemetry, kin: Kinematics) -> tuple[int, pin.SE3] | None:
    """(first row with a task frame, oMtask), or None when the run never made contact.

    The controller's own frame when the telemetry carries it (a run recorded by the session);
    else fitted to the rows after contact (Kabsch), or, when they spread too little to tell
    the axes (a hole found at once), the tool's orientation there (FK of the commanded q:
    the frame is the reference pose at contact, which the tool follows to within its
    admittance correction) with the origin that maps the row's tip onto its task position."""
    task = np.column_stack([tel.col("spiral_x"), tel.col("spiral_y"), tel.col("axial")])
    moved = np.flatnonzero(np.any(task != 0.0, axis=1))
    if not len(moved):
        return None
    first = int(moved[0])
    if tel.oMtask is not None:
        return first, tel.oMtask
    p_base = np.column_stack([tel.col("x"), tel.col("y"), tel.col("z")])
    fitted = _kabsch(task[first:], p_base[first:])
    if fitted is not None:
        return first, fitted
    q = tel.block("q1", tel.nq)[first]
    if not (np.isfinite(q).all() and np.isfinite(task[first]).all()):
        return None
    data = kin.model.createData()
    pin.framesForwardKinematics(kin.model, data, q)
    base_id, tool_id = kin.model.getFrameId(kin.base_frame), kin.model.getFrameId(kin.tool_frame)
    R = data.oMf[base_id].actInv(data.oMf[tool_id]).rotation
    return first, pin.SE3(R, p_base[first] - R @ task[first])


def _kabsch(p_task: np.ndarray, p_base: np.ndarray) -> pin.SE3 | None:
    """oMtask with p_base = oMtask * p_task best in least squares, None if the points do not
    spread MIN_SPREAD_M (RMS) in two directions."""
    ok = np.all(np.isfinite(p_task), axis=1) & np.all(np.isfinite(p_base), axis=1)
    p_task, p_base = p_task[ok], p_base[ok]
    if len(p_task) < 3:
        return None
    c_task, c_base = p_task.mean(axis=0), p_base.mean(axis=0)
    A, B = p_task - c_task, p_base - c_base
    spread = np.linalg.svd(A, compute_uv=False) / np.sqrt(len(A))
    if spread[1] < MIN_SPREAD_M:
        return None
    U, _, Vt = np.linalg.svd(A.T @ B)  # B ~ A R^T
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return pin.SE3(R, c_base - R @ c_task)


def hole_pose(app: AppConfig) -> pin.SE3:
    t = app.controller.task
    return hole_frame(t.hole_position_base, t.hole_normal_base)


def planned_spiral(search: SearchConfig, max_points: int = 600) -> np.ndarray:
    """(n, 2) points [m] of the configured spiral's curve out to its end radius (the same curve
    for both timings, as the operator view draws it)."""
    pitch = make_spiral(search).pitch
    spiral = ConstantSpeedSpiral(pitch, search.path_speed_mps, max_radius=search.max_radius_m)
    turns = search.max_radius_m / pitch
    return planned_path(spiral, search.max_radius_m, int(min(max_points, 60 * turns + 2)))


def path_points(p_task: np.ndarray, spacing_m: float) -> np.ndarray:
    """Indices of the travelled points kept: each at least spacing_m from the last kept."""
    keep = [0]
    last = p_task[0]
    for i in range(1, len(p_task)):
        if np.linalg.norm(p_task[i] - last) >= spacing_m:
            keep.append(i)
            last = p_task[i]
    return np.array(keep, dtype=int)
