"""Recorded runs for the replay's tests and bench/bench_replay.py: a short simulated assembly
stored in a run store as the controller's run writer stores it, and the same rows written as an
MCAP file following the topic contract of ISSUE10 / docs/mcap.md with the `mcap` library's
Writer (the real recorder, pipebolt's MCAP writer, is tested by its own tests).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import Writer

from pipebolt.demo import capture, summarize
from pipebolt.jsonsafe import json_safe
from pipebolt.rig import assemble, build_rig, give_true_payload
from pipebolt.runstore import RunStore
from pipebolt.telemetry import Recorder

VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
STAMP = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
SCHEMAS = {
    "pipebolt.WrenchStamped": {
        "type": "object",
        "properties": {
            "timestamp": STAMP,
            "frame_id": {"type": "string"},
            "force": VEC3,
            "torque": VEC3,
        },
    },
    "pipebolt.JointState": {
        "type": "object",
        "properties": {
            "timestamp": STAMP,
            "name": {"type": "array", "items": {"type": "string"}},
            "position": {"type": "array", "items": {"type": "number"}},
        },
    },
    "pipebolt.TaskState": {
        "type": "object",
        "properties": {
            "timestamp": STAMP,
            "phase": {"type": "string"},
            "spiral": {"type": "object"},
            "axial": {"type": "number"},
            "turns": {"type": "number"},
            "tip": VEC3,
        },
    },
    "foxglove.Log": {"type": "object"},
    "foxglove.FrameTransforms": {"type": "object"},
}


def record_run(app, kin, data_dir: Path, seed: int = 0) -> tuple[int, Recorder, dict]:
    """A short run (true payload, no calibration motion: ~15 s of robot time) on the simulator
    of `seed`, stored in data_dir/runs.sqlite as the run writer stores a finished run.
    Returns (run id, its recorder, its summary)."""
    a = app.model_copy(update={"sim": app.sim.model_copy(update={"seed": seed})})
    rig = build_rig(a, kin=kin)
    give_true_payload(rig)
    wall = time.perf_counter()
    assemble(rig)
    summary = summarize(capture(rig), time.perf_counter() - wall, None)
    data_dir.mkdir(parents=True, exist_ok=True)
    csv_path = data_dir / "telemetry.csv"
    rig.recorder.write_csv(csv_path)
    with RunStore(data_dir / "runs.sqlite") as store:
        run_id = store.create_run()
        summary.update(run_id=run_id, state="finished", seed=seed)
        store.finish_run(run_id, "finished", summary["result"], summary["success"],
                         json_safe(summary), csv_path.read_bytes())  # fmt: skip
    return run_id, rig.recorder, summary


def _stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def write_contract_mcap(
    path: Path,
    recorder: Recorder,
    joint_names: list[str],
    meta: dict,
    *,
    extra_topics: bool = True,
    skip: tuple[str, ...] = (),
) -> None:
    """The recorder's rows as an MCAP file per the contract (json messages, jsonschema
    schemas). extra_topics: also /tf and /robot_description (and a channel in another
    encoding), which the replay must ignore. skip: topics left out (for the error tests)."""
    data, cols = recorder.array(), recorder.columns
    c = {n: i for i, n in enumerate(cols)}
    nq = recorder.nq
    rows = list(recorder.csv_rows(data[:, :2]))  # the phase names, as the CSV writes them
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="pipebolt-tests")
        ids = {
            name: w.register_schema(name, SchemaEncoding.JSONSchema, json.dumps(s).encode())
            for name, s in SCHEMAS.items()
        }
        topics = {
            "/wrench": "pipebolt.WrenchStamped",
            "/wrench_desired": "pipebolt.WrenchStamped",
            "/joint_states": "pipebolt.JointState",
            "/task": "pipebolt.TaskState",
            "/phase": "foxglove.Log",
            "/result": "foxglove.Log",
        }
        if extra_topics:
            topics["/tf"] = "foxglove.FrameTransforms"
        ch = {
            topic: w.register_channel(topic, MessageEncoding.JSON, ids[schema])
            for topic, schema in topics.items()
            if topic not in skip
        }
        if extra_topics:
            ch["/robot_description"] = w.register_channel("/robot_description", "cdr", 0)

        def put(topic: str, t_ns: int, body: dict) -> None:
            if topic in ch:
                w.add_message(ch[topic], t_ns, json.dumps(body).encode(), t_ns)

        if extra_topics:
            put("/robot_description", int(data[0, 0] * 1e9), {"data": "<robot/>"})
        prev_phase = None
        for row, (_, phase, *_rest) in zip(data, rows, strict=True):
            t_ns = round(float(row[0]) * 1e9)
            stamp = _stamp(t_ns)
            for topic, k in (("/wrench", c["fx"]), ("/wrench_desired", c["fx_des"])):
                f, tq = row[k : k + 3], row[k + 3 : k + 6]
                put(topic, t_ns, {
                    "timestamp": stamp, "frame_id": "tool",
                    "force": dict(zip("xyz", f.tolist(), strict=True)),
                    "torque": dict(zip("xyz", tq.tolist(), strict=True)),
                })  # fmt: skip
            put("/joint_states", t_ns, {
                "timestamp": stamp, "name": joint_names,
                "position": row[c["q1"] : c["q1"] + nq].tolist(),
            })  # fmt: skip
            put("/task", t_ns, {
                "timestamp": stamp, "phase": phase,
                "spiral": {"x": float(row[c["spiral_x"]]), "y": float(row[c["spiral_y"]])},
                "axial": float(row[c["axial"]]), "turns": float(row[c["turns"]]),
                "tip": {"x": float(row[c["x"]]), "y": float(row[c["y"]]), "z": float(row[c["z"]])},
            })  # fmt: skip
            if extra_topics:
                put("/tf", t_ns, {"transforms": []})
            if phase != prev_phase:
                put("/phase", t_ns, {"timestamp": stamp, "level": 2, "message": phase,
                                     "name": "pipebolt.phase", "file": "", "line": 0})  # fmt: skip
                prev_phase = phase
        t_end = round(float(data[-1, 0]) * 1e9)
        put("/result", t_end, {"timestamp": _stamp(t_end), "level": 2,
                               "message": f"{meta.get('result')}: {meta.get('reason', '')}",
                               "name": "pipebolt.result", "file": "", "line": 0})  # fmt: skip
        w.add_metadata("pipebolt.run", {k: str(v) for k, v in meta.items()})
        w.finish()


def urdf_joint_names(urdf_path: Path) -> list[str]:
    import xml.etree.ElementTree as ET

    root = ET.parse(urdf_path).getroot()
    return [j.get("name") for j in root.iter("joint") if j.get("type") not in ("fixed", None)]


def rows_close(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal to the CSV's 6 significant digits."""
    return bool(np.allclose(a, b, rtol=1e-5, atol=1e-9))
