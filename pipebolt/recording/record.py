"""A run as an MCAP file that opens in Foxglove: the topics and schemas of docs/mcap.md.

Written with the `mcap` library (its Writer, zstd-compressed chunks) and json messages with
jsonschema schemas, not with foxglove-sdk's `open_mcap` and channels: the SDK's channels and
sinks belong to a Context (the global one unless told otherwise), so a file written from the
writer thread would also feed any other sink on that context (a live WebSocket server) and
its channels outlive the file; its typed Foxglove messages are protobuf-encoded, so every
reader (the tests, `pipebolt replay`) would need a protobuf decoder. The `mcap` Writer is a
plain object per file: one call writes one run, from any thread, nothing shared; each
message carries its own log time, the robot time `t` of its telemetry row.

Time: log_time = publish_time = the row's `t` in integer ns, so the file's time range is the
telemetry's [first t, last t]. Every telemetry row gives one /wrench, /wrench_desired,
/joint_states and /task message; /tf is decimated to ~TF_HZ; /spiral is resent every
SPIRAL_PERIOD_S of robot time while the travelled path grows; /phase when the phase changes
(and at the first row); /result at the last row; /robot_description at the first."""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.writer import CompressionType, Writer

from ..settings import AppConfig
from . import messages as m
from .files import write_atomic
from .recorded import Telemetry, TelemetryError
from .scene import (
    ArmFrames,
    hole_pose,
    kinematics_for,
    path_points,
    planned_spiral,
    pose,
    task_frame,
)
from .schemas import JSON, JSONSCHEMA, TOPICS, schema_bytes

TF_HZ = 30.0  # /tf rate [Hz] (every k-th row, k from the row spacing)
SPIRAL_PERIOD_S = 0.5  # /spiral update period [s of robot time]
PATH_SPACING_M = 2e-4  # travelled path: a point every 0.2 mm of tip travel
METADATA = "pipebolt.run"


@dataclass
class McapStats:
    path: Path
    size_bytes: int = 0
    write_s: float = 0.0
    messages: dict[str, int] = field(default_factory=dict)


def pipebolt_version() -> str:
    try:
        return version("pipebolt")
    except PackageNotFoundError:
        return "unknown"


def run_metadata(summary: dict, **fields: Any) -> dict[str, str]:
    """The "pipebolt.run" metadata record: run_id, seed, result, state, started_at, version
    (and success, reason); `fields` (run_id, state, started_at) override the summary's."""
    src = {**summary, **fields}
    keys = ("run_id", "seed", "result", "reason", "success", "state", "started_at")
    meta = {k: "" if src.get(k) is None else str(src[k]) for k in keys}
    meta["pipebolt_version"] = pipebolt_version()
    return meta


def write_run_mcap(
    path: Path, tel: Telemetry, app: AppConfig, summary: dict, metadata: dict[str, str]
) -> McapStats:
    """Write the run (its telemetry, the summary's result) atomically to `path`."""
    t0 = time.perf_counter()
    stats = McapStats(path)
    stats.messages = write_atomic(path, lambda fh: _write(fh, tel, app, summary, metadata))
    stats.write_s = time.perf_counter() - t0
    stats.size_bytes = path.stat().st_size
    return stats


class _Channels:
    def __init__(self, writer: Writer):
        self.writer = writer
        schemas: dict[str, int] = {}
        self.ids: dict[str, int] = {}
        for topic, (name, schema) in TOPICS.items():
            if name not in schemas:
                schemas[name] = writer.register_schema(name, JSONSCHEMA, schema_bytes(schema))
            self.ids[topic] = writer.register_channel(topic, JSON, schemas[name])
        self.counts = dict.fromkeys(TOPICS, 0)

    def put(self, topic: str, ns: int, msg: dict) -> None:
        data = json.dumps(msg, separators=(",", ":")).encode()
        self.writer.add_message(self.ids[topic], ns, data, ns, self.counts[topic])
        self.counts[topic] += 1


def _rows(data: np.ndarray) -> list[list[Any]]:
    """Rows as Python floats; a non-finite value becomes None (JSON has no NaN)."""
    rows = data.tolist()
    if not np.isfinite(data).all():
        rows = [[v if math.isfinite(v) else None for v in r] for r in rows]
    return rows


def _write(fh: IO[bytes], tel: Telemetry, app: AppConfig, summary: dict, meta: dict) -> dict:
    kin = kinematics_for(app)
    if tel.nq != kin.nq:
        raise TelemetryError(
            f"the telemetry has {tel.nq} joint columns, the configured robot "
            f"({app.controller.robot.dir}) {kin.nq} joints"
        )
    writer = Writer(fh, compression=CompressionType.ZSTD)
    writer.start(profile="", library=f"pipebolt {meta.get('pipebolt_version', '')}")
    out = _Channels(writer)
    writer.add_metadata(METADATA, meta)
    if len(tel):
        _messages(out, tel, app, summary, kin)
        urdf = kin.urdf_path.read_bytes()
        first_ns = _ns(tel.data[0, 0])
        writer.add_attachment(0, first_ns, "robot.urdf", "application/xml", urdf)
    writer.finish()
    return out.counts


def _ns(t: float) -> int:
    return max(0, round(t * 1e9))


def _messages(out: _Channels, tel: Telemetry, app: AppConfig, summary: dict, kin) -> None:
    cols = tel.columns
    ns = [_ns(t) for t in tel.data[:, 0].tolist()]
    rows = _rows(tel.data)
    iw, iwd, ix = cols.index("fx"), cols.index("fx_des"), cols.index("x")
    iq, isp = cols.index("q1"), cols.index("spiral_x")
    nq, joints = kin.nq, kin.joint_names
    out.put("/robot_description", ns[0], {"data": kin.urdf_path.read_text()})
    arm = ArmFrames(kin)
    hole = pose(hole_pose(app))
    task = task_frame(tel, kin)
    spiral = _SpiralScene(out, tel, app, task)
    dt_row = float(np.median(np.diff(tel.data[:, 0]))) if len(tel) > 1 else 1.0
    tf_every = max(1, round(1.0 / (TF_HZ * dt_row))) if dt_row > 0 else 1
    last_phase = None
    for i, (r, n) in enumerate(zip(rows, ns, strict=True)):
        ts = m.stamp(n)
        out.put("/wrench", n, m.wrench(ts, r[iw : iw + 6]))
        out.put("/wrench_desired", n, m.wrench(ts, r[iwd : iwd + 6]))
        out.put("/joint_states", n, m.joint_state(ts, joints, r[iq : iq + nq]))
        phase = tel.phases[i]
        out.put("/task", n, m.task_state(ts, phase, r[isp : isp + 2], r[isp + 2], r[isp + 3],
                                         r[ix : ix + 3]))  # fmt: skip
        if phase != last_phase:
            out.put("/phase", n, m.log(ts, m.INFO, phase, "pipebolt.phase"))
            last_phase = phase
        if i % tf_every == 0 or i == len(rows) - 1:
            fixed = {"hole": hole}
            if task is not None and i >= task[0]:
                fixed["task"] = pose(task[1])
            tf = m.frame_transforms(ts, arm, tel.data[i, iq : iq + nq], fixed)
            if tf is not None:
                out.put("/tf", n, tf)
        spiral.at(i, n)
    ok = bool(summary.get("success"))
    text = summary.get("result") or ""
    if summary.get("reason"):
        text += f": {summary['reason']}"
    level = m.INFO if ok else m.ERROR
    out.put("/result", ns[-1], m.log(m.stamp(ns[-1]), level, text, "pipebolt.result"))


class _SpiralScene:
    """/spiral: the planned spiral (task plane, z = 0) and the travelled tip path in the task
    frame, resent whole every SPIRAL_PERIOD_S while the path grows. Without a task frame (no
    contact) one update draws the planned spiral in the hole frame."""

    def __init__(self, out: _Channels, tel: Telemetry, app: AppConfig, task):
        self.out = out
        xy = planned_spiral(app.controller.search)
        self.planned = m.points(np.column_stack([xy, np.zeros(len(xy))]))
        self.first = None if task is None else task[0]
        self.kept: np.ndarray = np.zeros(0, dtype=int)
        self.points: list[dict] = []
        if self.first is not None:
            p_task = np.column_stack([tel.col("spiral_x"), tel.col("spiral_y"), tel.col("axial")])
            p_task = np.nan_to_num(p_task[self.first :])
            self.kept = self.first + path_points(p_task, PATH_SPACING_M)
            self.points = m.points(p_task)
        self.last_row = len(tel) - 1
        self.next_t: int | None = None
        self.sent = -1  # travelled points in the last update

    def at(self, i: int, ns: int) -> None:
        if self.first is None:
            if i == 0:
                self.out.put("/spiral", ns, m.spiral_scene(m.stamp(ns), "hole", self.planned, []))
            return
        if i < self.first:
            return
        if self.next_t is not None and ns < self.next_t and i != self.last_row:
            return
        n = int(np.searchsorted(self.kept, i, side="right"))
        if n != self.sent:
            path = [self.points[k - self.first] for k in self.kept[:n].tolist()]
            self.out.put("/spiral", ns, m.spiral_scene(m.stamp(ns), "task", self.planned, path))
            self.sent = n
        self.next_t = ns + round(SPIRAL_PERIOD_S * 1e9)
