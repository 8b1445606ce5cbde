"""The messages of the MCAP topics (docs/mcap.md) as JSON-ready dicts: one builder per schema of
pipebolt.recording.schemas, shared by the files (recording.record) and the live Foxglove sink."""

from __future__ import annotations

from typing import Any

import numpy as np

from .scene import ArmFrames, Pose

INFO, ERROR = 2, 4  # foxglove.Log levels
PLANNED_RGBA = {"r": 0.35, "g": 0.55, "b": 0.95, "a": 0.9}
TRAVELLED_RGBA = {"r": 1.0, "g": 0.55, "b": 0.1, "a": 1.0}
IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}

Msg = dict[str, Any]


def stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def xyz(v) -> dict[str, float]:
    return {"x": v[0], "y": v[1], "z": v[2]}


def wrench(ts: dict, w) -> Msg:
    """w: [fx, fy, fz, tx, ty, tz] in the tool frame [N, N*m]."""
    return {"timestamp": ts, "frame_id": "tool", "force": xyz(w[0:3]), "torque": xyz(w[3:6])}


def joint_state(ts: dict, names: list[str], q) -> Msg:
    return {"timestamp": ts, "name": names, "position": list(q)}


def task_state(ts: dict, phase: str, spiral_xy, axial, turns, tip) -> Msg:
    return {"timestamp": ts, "phase": phase, "spiral": {"x": spiral_xy[0], "y": spiral_xy[1]},
            "axial": axial, "turns": turns, "tip": xyz(tip)}  # fmt: skip


def log(ts: dict, level: int, message: str, name: str) -> Msg:
    return {"timestamp": ts, "level": level, "message": message, "name": name, "file": "",
            "line": 0}  # fmt: skip


def transform(ts: dict, parent: str, child: str, p: Pose) -> Msg:
    q = p.rotation
    rot = {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}
    return {"timestamp": ts, "parent_frame_id": parent, "child_frame_id": child,
            "translation": xyz(p.translation), "rotation": rot}  # fmt: skip


def frame_transforms(ts: dict, arm: ArmFrames, q: np.ndarray, fixed: dict[str, Pose]) -> Msg | None:
    """The arm's frames at q, and `fixed` (child -> pose in the base frame: hole, task).
    None when q is not finite."""
    if not np.isfinite(q).all():
        return None
    base = arm.kin.base_frame
    tfs = [transform(ts, par, child, p) for par, child, p in arm.transforms(q)]
    tfs += [transform(ts, base, child, p) for child, p in fixed.items()]
    return {"transforms": tfs}


def points(p: np.ndarray) -> list[dict[str, float]]:
    """(n, 3) points [m] as foxglove.Point3, rounded to 0.1 um."""
    return [{"x": x, "y": y, "z": z} for x, y, z in np.round(p, 7).tolist()]


def spiral_scene(ts: dict, frame: str, planned: list, travelled: list) -> Msg:
    """planned, travelled: foxglove.Point3 lists (travelled may be empty: not drawn)."""
    lines = [(planned, PLANNED_RGBA, "planned", 4e-4)]
    if travelled:
        lines.append((travelled, TRAVELLED_RGBA, "travelled", 6e-4))
    entities = [
        {"timestamp": ts, "frame_id": frame, "id": name, "lifetime": {"sec": 0, "nsec": 0},
         "frame_locked": True, "lines": [{
             "type": 0, "pose": {"position": xyz([0.0, 0.0, 0.0]), "orientation": IDENTITY},
             "thickness": width, "scale_invariant": False, "points": pts, "color": rgba,
             "colors": [], "indices": []}]}
        for pts, rgba, name, width in lines
    ]  # fmt: skip
    return {"deletions": [], "entities": entities}
