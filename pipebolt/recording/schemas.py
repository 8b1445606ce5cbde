"""The JSON Schemas of the MCAP topics (docs/mcap.md): pipebolt's own message types and the
Foxglove ones a run uses (foxglove.FrameTransforms, foxglove.SceneUpdate, foxglove.Log).

Messages are `json`-encoded with `jsonschema` schemas: Foxglove recognises its own types by the
schema name and lists (and plots) every field of the others. The Foxglove schemas here hold
the fields pipebolt writes, under Foxglove's names and meanings (foxglove.dev message schemas).
"""

from __future__ import annotations

import json
from typing import Any

JSON = "json"  # message encoding
JSONSCHEMA = "jsonschema"  # schema encoding

Schema = dict[str, Any]


def _num(description: str) -> Schema:
    return {"type": "number", "description": description}


def _obj(title: str | None, description: str, **props: Schema) -> Schema:
    out: Schema = {"type": "object", "description": description, "properties": props}
    if title:
        out["title"] = title
    return out


TIME = {
    "type": "object",
    "title": "time",
    "description": "robot time since the session started",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
}


def _vec3(title: str, unit: str, what: str) -> Schema:
    return _obj(title, what, **{k: _num(f"{k} [{unit}]") for k in "xyz"})


QUAT = _obj("foxglove.Quaternion", "rotation", **{k: _num(k) for k in "xyzw"})
COLOR = _obj("foxglove.Color", "RGBA in [0, 1]", **{k: _num(k) for k in "rgba"})
POSE = _obj(
    "foxglove.Pose", "pose", position=_vec3("foxglove.Vector3", "m", "position"), orientation=QUAT
)


def wrench_stamped() -> Schema:
    return _obj(
        "pipebolt.WrenchStamped",
        "wrench the tool applies to the environment, compensated and filtered "
        "(docs/conventions.md), torque about the frame's origin",
        timestamp=TIME,
        frame_id={"type": "string", "description": "the frame the wrench is expressed in"},
        force=_vec3("pipebolt.Force", "N", "force"),
        torque=_vec3("pipebolt.Torque", "N*m", "torque"),
    )


def joint_state() -> Schema:
    return _obj(
        "pipebolt.JointState",
        "commanded joint positions, URDF joint order",
        timestamp=TIME,
        name={"type": "array", "items": {"type": "string"}, "description": "URDF joint names"},
        position={"type": "array", "items": {"type": "number"}, "description": "[rad]"},
    )


def task_state() -> Schema:
    return _obj(
        "pipebolt.TaskState",
        "the assembly: phase, spiral search and screwing progress",
        timestamp=TIME,
        phase={"type": "string", "description": "assembly phase (calibrate while calibrating)"},
        spiral=_obj(
            "pipebolt.TaskXY",
            "bolt tip in the task plane (frozen at contact) [m]",
            x=_num("[m]"),
            y=_num("[m]"),
        ),
        axial=_num("tip travel along task z, into the hole, since contact [m]"),
        turns=_num("bolt turns since the screwing began"),
        tip=_vec3("pipebolt.Point", "m", "bolt tip in the base frame"),
    )


def robot_description() -> Schema:
    return _obj(None, "the robot's URDF", data={"type": "string", "description": "URDF XML"})


def frame_transforms() -> Schema:
    transform = _obj(
        "foxglove.FrameTransform",
        "a transform between two frames: the pose of the child frame in the parent frame",
        timestamp=TIME,
        parent_frame_id={"type": "string", "description": "parent frame"},
        child_frame_id={"type": "string", "description": "child frame"},
        translation=_vec3("foxglove.Vector3", "m", "translation"),
        rotation=QUAT,
    )
    return _obj(
        "foxglove.FrameTransforms",
        "frame transforms",
        transforms={"type": "array", "items": transform},
    )


def scene_update() -> Schema:
    line = _obj(
        "foxglove.LinePrimitive",
        "a line of points",
        type={"type": "integer", "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"},
        pose=POSE,
        thickness=_num("line width"),
        scale_invariant={"type": "boolean", "description": "thickness in pixels"},
        points={"type": "array", "items": _vec3("foxglove.Point3", "m", "point")},
        color=COLOR,
        colors={"type": "array", "items": COLOR},
        indices={"type": "array", "items": {"type": "integer"}},
    )
    entity = _obj(
        "foxglove.SceneEntity",
        "a visual element in a 3D scene",
        timestamp=TIME,
        frame_id={"type": "string", "description": "frame of reference"},
        id={"type": "string", "description": "replaces an earlier entity of the same id"},
        lifetime=TIME | {"title": "duration"},
        frame_locked={"type": "boolean", "description": "follows its frame"},
        lines={"type": "array", "items": line},
    )
    return _obj(
        "foxglove.SceneUpdate",
        "an update to the entities of a 3D scene",
        deletions={"type": "array", "items": {"type": "object"}},
        entities={"type": "array", "items": entity},
    )


def log() -> Schema:
    return _obj(
        "foxglove.Log",
        "a log message",
        timestamp=TIME,
        level={"type": "integer", "description": "1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL"},
        message={"type": "string", "description": "log message"},
        name={"type": "string", "description": "process or node name"},
        file={"type": "string", "description": "file name"},
        line={"type": "integer", "minimum": 0, "description": "line number"},
    )


# topic -> (schema name, schema)
TOPICS: dict[str, tuple[str, Schema]] = {
    "/robot_description": ("std_msgs/String", robot_description()),
    "/wrench": ("pipebolt.WrenchStamped", wrench_stamped()),
    "/wrench_desired": ("pipebolt.WrenchStamped", wrench_stamped()),
    "/joint_states": ("pipebolt.JointState", joint_state()),
    "/task": ("pipebolt.TaskState", task_state()),
    "/tf": ("foxglove.FrameTransforms", frame_transforms()),
    "/spiral": ("foxglove.SceneUpdate", scene_update()),
    "/phase": ("foxglove.Log", log()),
    "/result": ("foxglove.Log", log()),
}


def schema_bytes(schema: Schema) -> bytes:
    return json.dumps(schema, separators=(",", ":")).encode()
