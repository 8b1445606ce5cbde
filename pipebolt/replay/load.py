"""Read a recorded run into a Track (pipebolt/replay/track.py), from any of its three forms:

- a run id: the telemetry CSV BLOB and the summary of ``<data-dir>/runs.sqlite`` (runstore.py);
- a ``.mcap`` file, per the MCAP contract of docs/mcap.md: /joint_states, /wrench,
  /wrench_desired and /task (one message per telemetry row, log_time = the row's robot time in
  ns), /result (a foxglove.Log) and the metadata record ``pipebolt.run``; other topics are
  ignored;
- a telemetry CSV file (the Recorder's columns, as ``demo --headless`` writes telemetry.csv).

Every problem is a ReplayError whose message names the source and what was wrong.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from .track import ReplayError, RunInfo, Track, from_columns, make_track

MCAP_TOPICS = ("/joint_states", "/wrench", "/wrench_desired", "/task")


def load(source: str, data_dir: Path) -> Track:
    """`source`: a run id (digits) in data_dir/runs.sqlite, or a .mcap / .csv file."""
    if source.isdigit():
        return load_run(data_dir / "runs.sqlite", int(source))
    path = Path(source)
    if not path.is_file():
        raise ReplayError(
            f"{source}: no such file, and not a run id (a run id is digits, e.g. 12; "
            "a file is a .mcap or a telemetry .csv)"
        )
    if path.suffix.lower() == ".mcap":
        return load_mcap(path)
    return load_csv_bytes(path.read_bytes(), RunInfo(source=str(path)))


# ---- the run store -------------------------------------------------------------------------
def load_run(db_path: Path, run_id: int) -> Track:
    from ..runstore import RunStore

    if not db_path.is_file():
        raise ReplayError(f"run {run_id}: no run store at {db_path} (see --data-dir)")
    with RunStore(db_path) as store:
        row = store.get_run(run_id)
        if row is None:
            newest = [r["id"] for r in store.list_runs(limit=5)]
            known = f"newest runs: {', '.join(map(str, newest))}" if newest else "no runs yet"
            raise ReplayError(f"run {run_id}: not in {db_path} ({known})")
        blob = store.telemetry_csv(run_id)
    source = f"run {run_id} of {db_path}"
    if blob is None:
        raise ReplayError(f"{source}: has no telemetry (state {row['state']})")
    summary = row["summary"] or {}
    info = RunInfo(
        source=source,
        run_id=run_id,
        result=row["result"] or summary.get("result"),
        reason=str(summary.get("reason") or ""),
        state=row["state"],
    )
    return load_csv_bytes(blob, info)


# ---- CSV -------------------------------------------------------------------------------------
def load_csv_bytes(blob: bytes, info: RunInfo) -> Track:
    try:
        rows = list(csv.reader(io.StringIO(blob.decode("utf-8"))))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ReplayError(f"{info.source}: not a telemetry CSV ({exc})") from None
    if not rows or "t" not in rows[0] or "phase" not in rows[0]:
        raise ReplayError(
            f"{info.source}: not a telemetry CSV (its first line must name the columns "
            "t, phase, fx, ...; a run's MCAP file must end in .mcap)"
        )
    names, body = rows[0], [r for r in rows[1:] if r]
    k = names.index("phase")
    try:
        data = np.array(
            [[0.0 if i == k else float(v) for i, v in enumerate(r)] for r in body], dtype=float
        ).reshape(len(body), len(names))
    except ValueError as exc:
        raise ReplayError(f"{info.source}: a row is not numbers ({exc})") from None
    return from_columns(names, data, [r[k] for r in body], info)


# ---- MCAP ------------------------------------------------------------------------------------
def load_mcap(path: Path) -> Track:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    source = str(path)
    topics: dict[str, tuple[list[int], list[dict]]] = {t: ([], []) for t in MCAP_TOPICS}
    meta: dict[str, str] = {}
    result_log: dict | None = None
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            for _, channel, message in reader.iter_messages(
                topics=[*MCAP_TOPICS, "/result"], log_time_order=False
            ):
                if channel.message_encoding != "json":
                    continue
                body = json.loads(message.data)
                if channel.topic == "/result":
                    result_log = body
                else:
                    times, bodies = topics[channel.topic]
                    times.append(message.log_time)
                    bodies.append(body)
            for record in reader.iter_metadata():
                if record.name == "pipebolt.run":
                    meta = dict(record.metadata)
    except (McapError, OSError, ValueError, EOFError) as exc:
        raise ReplayError(
            f"{source}: not a readable MCAP file ({type(exc).__name__}: {exc})"
        ) from None
    missing = [t for t in MCAP_TOPICS if not topics[t][0]]
    if missing:
        raise ReplayError(
            f"{source}: not a pipebolt run, no messages on {', '.join(missing)} "
            f"(a run has {', '.join(MCAP_TOPICS)})"
        )
    result = meta.get("result") or None
    info = RunInfo(
        source=source,
        run_id=_int_or_none(meta.get("run_id")),
        result=result,
        reason=_reason(str((result_log or {}).get("message") or ""), result),
        state=meta.get("state") or None,
    )
    try:
        return _mcap_track(topics, info)
    except (KeyError, TypeError, IndexError) as exc:
        raise ReplayError(f"{source}: a message lacks a field of the contract ({exc!r})") from None


def _mcap_track(topics: dict[str, tuple[list[int], list[dict]]], info: RunInfo) -> Track:
    """The /joint_states times are the rows; the other topics are matched to them by log time
    (the contract gives every topic every row; a missing one takes the sample before)."""
    times, joints = topics["/joint_states"]
    t_ns = np.asarray(times, dtype=np.int64)

    def on_rows(topic: str, values: list) -> np.ndarray:
        own = np.asarray(topics[topic][0], dtype=np.int64)
        order = np.argsort(own, kind="stable")
        i = np.clip(np.searchsorted(own[order], t_ns, side="right") - 1, 0, len(own) - 1)
        return np.asarray(values, dtype=object)[order][i]

    wrench = [_wrench(m) for m in topics["/wrench"][1]]
    desired = [_wrench(m) for m in topics["/wrench_desired"][1]]
    task = topics["/task"][1]
    task_rows = on_rows("/task", list(range(len(task))))
    tasks = [task[int(k)] for k in task_rows]
    return make_track(
        t=t_ns * 1e-9,
        phase=[str(m["phase"]) for m in tasks],
        wrench=np.array(list(on_rows("/wrench", wrench)), dtype=float).reshape(-1, 6),
        wrench_desired=np.array(list(on_rows("/wrench_desired", desired)), dtype=float).reshape(
            -1, 6
        ),
        tip=np.array([[m["tip"][a] for a in "xyz"] for m in tasks], dtype=float),
        q=np.array([m["position"] for m in joints], dtype=float),
        spiral=np.array([[m["spiral"]["x"], m["spiral"]["y"]] for m in tasks], dtype=float),
        axial=np.array([m["axial"] for m in tasks], dtype=float),
        turns=np.array([m["turns"] for m in tasks], dtype=float),
        info=info,
    )


def _wrench(m: dict[str, Any]) -> list[float]:
    f, tq = m["force"], m["torque"]
    return [f["x"], f["y"], f["z"], tq["x"], tq["y"], tq["z"]]


def _reason(message: str, result: str | None) -> str:
    """The /result Log's text without a leading result code ("jam: rotation stalled ...")."""
    if result and message.startswith(result):
        message = message[len(result) :].lstrip(" :,-")
    return message


def _int_or_none(v: Any) -> int | None:
    try:
        return int(v)
    except (TypeError, ValueError):
        return None
