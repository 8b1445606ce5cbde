"""The viser scene of the operator view: robot, plate, rings, spiral, arrows, and their updates.

Static geometry is sent once, in ``Scene.__init__``; per tick ``update_robot`` and
``update_task`` move poses and the two wrench arrows. Frames as in docs/conventions.md: the
base frame (URDF ``base_link``) at the scene root, the wrench in the tool frame (``/tcp``), the
spiral, travelled target and located hole in the task frame (``/task``).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
import trimesh
import viser
import viser.transforms as vtf
from viser.extras import ViserUrdf

from controller.config import ControllerConfig
from controller.spiral import ConstantSpeedSpiral, planned_path
from controller.task import hole_frame

if TYPE_CHECKING:
    from server.viser_view import Telemetry, ViewConfig

FORCE_RGB = (220, 30, 30)
TORQUE_RGB = (30, 60, 220)
NOMINAL_RGB = (20, 20, 20)
LOCATED_RGB = (20, 190, 60)
PLANNED_RGB = (0, 170, 230)
TRAVELLED_RGB = (255, 140, 0)


def _urdf_joint_order(urdf_path: Path) -> list[str]:
    """Movable joints in file order: the telemetry's q order (docs/conventions.md)."""
    root = ET.parse(urdf_path).getroot()
    return [j.get("name") for j in root.iter("joint") if j.get("type") not in ("fixed", None)]


def _ring(r_in: float, r_out: float, height: float) -> trimesh.Trimesh:
    return trimesh.creation.annulus(r_min=r_in, r_max=r_out, height=height, sections=48)


def _wxyz(rot: np.ndarray) -> np.ndarray:
    return vtf.SO3.from_matrix(rot).wxyz


class ArmUrdf(ViserUrdf):
    """ViserUrdf whose update_cfg, after the first (which places every frame), sets only the
    frames of the moving joints (a fixed joint's frame never changes) and turns rotations into
    quaternions with Pinocchio: viser's own goes through ``SO3.from_matrix`` for every joint
    frame, and that was most of a scene update's time: update_cfg takes 2-4 x less here
    (10 frames set, 6 of them moving; measured with bench/bench_replay.py's arm)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._moving = [
            (joint, frame)
            for joint, frame in zip(self._joint_map_values, self._joint_frames, strict=True)
            if joint.type != "fixed"
        ]
        self._placed = False

    def update_cfg(self, configuration: np.ndarray) -> None:
        if not self._placed:
            super().update_cfg(configuration)
            self._placed = True
            return
        urdf = self._urdf
        urdf.update_cfg(configuration)
        for joint, frame in self._moving:
            T = urdf.get_transform(
                joint.child, joint.parent, collision_geometry=not self._load_meshes
            )
            x, y, z, w = pin.Quaternion(T[:3, :3]).coeffs().tolist()  # Pinocchio order x, y, z, w
            frame.wxyz = (w, x, y, z)
            frame.position = T[:3, 3] * self._scale


class Scene:
    """The scene nodes; built (and sent) once on construction."""

    def __init__(
        self, server: viser.ViserServer, config: ControllerConfig, urdf_path: Path, view: ViewConfig
    ) -> None:
        self.server = server
        s, v = server.scene, view
        s.add_grid("/grid", width=2.0, height=2.0, cell_size=0.1, section_size=0.5)
        s.add_frame("/robot", show_axes=False)
        self.urdf = ArmUrdf(
            server, urdf_path, root_node_name="/robot", mesh_color_override=(200, 120, 40)
        )
        names = list(self.urdf.get_actuated_joint_names())
        file_order = _urdf_joint_order(urdf_path)
        self._q_index = np.array([file_order.index(n) for n in names])  # telemetry -> yourdfpy

        task = config.task
        oMhole = hole_frame(task.hole_position_base, task.hole_normal_base)
        self.oMhole = oMhole
        hole_q, hole_p = _wxyz(oMhole.rotation), oMhole.translation
        s.add_frame("/hole", show_axes=False, wxyz=hole_q, position=hole_p)
        s.add_box(
            "/hole/plate",
            color=(150, 150, 160),
            dimensions=(v.plate_size_m, v.plate_size_m, v.plate_thickness_m),
            position=(0.0, 0.0, -v.plate_thickness_m / 2),  # surface at the hole plane
        )
        r = v.hole_radius_m
        ring = _ring(0.6 * r, r, 1e-3)
        s.add_mesh_simple(
            "/hole/nominal",
            ring.vertices,
            ring.faces,
            color=NOMINAL_RGB,
            position=(0.0, 0.0, 0.5e-3),
        )

        # task frame: z into the hole. Before contact, a guess: the hole frame turned by pi
        # about x (tool z = -hole z); the telemetry's task_origin/task_wxyz replaces it.
        flip = np.diag([1.0, -1.0, -1.0])
        self._task_default = (_wxyz(oMhole.rotation @ flip), hole_p.copy())
        self.task = s.add_frame(
            "/task", show_axes=False, wxyz=self._task_default[0], position=self._task_default[1]
        )
        self._pitch_drawn = -1.0
        self.planned: Any = None
        self._draw_planned(config.search.pitch_m, config.search)
        self.target = s.add_icosphere("/task/target", radius=1.2e-3, color=PLANNED_RGB)
        located = _ring(0.6 * r, r, 1e-3)
        self.located = s.add_mesh_simple(
            "/task/located",
            located.vertices,
            located.faces,
            color=LOCATED_RGB,
            position=(0.0, 0.0, -1.0e-3),
            visible=False,
        )  # task z points into the plate: -1 mm is just in front of its surface

        self.tcp = s.add_frame("/tcp", axes_length=0.03, axes_radius=0.0015)
        arrow = dict(shaft_radius=0.0025, head_radius=0.006, head_length=0.012)
        zero = np.zeros((1, 2, 3))
        self.force_arrow = s.add_arrows("/tcp/force", zero, colors=FORCE_RGB, **arrow)
        self.torque_arrow = s.add_arrows("/tcp/torque", zero, colors=TORQUE_RGB, **arrow)

        cam = server.initial_camera
        cam.position, cam.look_at, cam.up = (1.05, -0.85, 0.75), (0.4, 0.0, 0.3), (0, 0, 1)

    def _draw_planned(self, pitch: float, search) -> None:
        """The planned spiral (same curve for both spiral timings) as line segments, once."""
        spiral = ConstantSpeedSpiral(pitch, search.path_speed_mps, max_radius=search.max_radius_m)
        turns = search.max_radius_m / pitch
        xy = planned_path(spiral, search.max_radius_m, int(min(2000, 60 * turns + 2)))
        pts = np.column_stack([xy, np.zeros(len(xy))])
        segs = np.stack([pts[:-1], pts[1:]], axis=1)
        if self.planned is not None:
            self.planned.remove()
        self.planned = self.server.scene.add_line_segments(
            "/task/planned", segs, colors=PLANNED_RGB, thickness=0.4e-3
        )
        self._pitch_drawn = pitch
        self._search = search

    def update_robot(self, msg: Telemetry, force_mm_per_N: float, torque_mm_per_Nm: float) -> None:
        """Arm joints, tool pose and the wrench arrows (scales from the GUI, in mm per unit)."""
        q = msg.get("q")
        if q is not None:
            self.urdf.update_cfg(np.asarray(q, dtype=float)[self._q_index])
        p, wxyz = msg.get("tool_position"), msg.get("tool_wxyz")
        if p is not None and wxyz is not None:
            self.tcp.position, self.tcp.wxyz = np.asarray(p), np.asarray(wxyz)
        w = msg.get("wrench")
        if w is None:
            return
        w = np.asarray(w, dtype=float)
        for arrow, vec, scale in (
            (self.force_arrow, w[:3], force_mm_per_N * 1e-3),
            (self.torque_arrow, w[3:], torque_mm_per_Nm * 1e-3),
        ):
            end = vec * scale
            shown = bool(np.linalg.norm(end) > 2e-3)  # shorter: a lone arrow head, hide it
            if shown:
                arrow.points = np.array([[[0.0, 0.0, 0.0], end]])
            arrow.visible = shown

    def update_task(self, msg: Telemetry) -> None:
        """Task frame, planned spiral (redrawn when its pitch changes), target, located hole."""
        origin, wxyz = msg.get("task_origin"), msg.get("task_wxyz")
        if origin is not None and wxyz is not None:
            self.task.position, self.task.wxyz = np.asarray(origin), np.asarray(wxyz)
        else:
            self.task.wxyz, self.task.position = self._task_default
        spiral = msg.get("spiral") or {}
        pitch = spiral.get("planned_pitch")
        if pitch and abs(pitch - self._pitch_drawn) > 1e-9 and pitch > 0:
            self._draw_planned(float(pitch), self._search)
        if spiral.get("x") is not None and spiral.get("y") is not None:
            self.target.position = (float(spiral["x"]), float(spiral["y"]), 0.0)
        located = msg.get("located_hole")
        if located is not None:
            self.located.position = (float(located[0]), float(located[1]), -1.0e-3)
        self.located.visible = located is not None
