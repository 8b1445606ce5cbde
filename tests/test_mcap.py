"""MCAP recording (docs/mcap.md): read back with the `mcap` reader. The demo's `--mcap` file
(built from its telemetry.csv), the controller session's file (built from the Recorder by the
writer thread's child process), a write that fails, and GET /runs/{id}/run.mcap."""

from __future__ import annotations

import csv
import io
import json
from collections import defaultdict
from pathlib import Path

import helpers
import numpy as np
import pytest
from mcap.reader import make_reader
from test_server_api import API, AUTH, FakeLink, make_client

from pipebolt.cli import main
from pipebolt.recording.files import mcap_path
from pipebolt.recording.recorded import Telemetry
from pipebolt.recording.scene import task_frame
from pipebolt.recording.schemas import TOPICS
from pipebolt.runstore import RunStore
from pipebolt.session import Session

pytestmark = pytest.mark.slow

PER_ROW = ("/wrench", "/wrench_desired", "/joint_states", "/task")
SCHEMAS = {
    "/wrench": "pipebolt.WrenchStamped",
    "/wrench_desired": "pipebolt.WrenchStamped",
    "/joint_states": "pipebolt.JointState",
    "/task": "pipebolt.TaskState",
    "/tf": "foxglove.FrameTransforms",
    "/spiral": "foxglove.SceneUpdate",
    "/phase": "foxglove.Log",
    "/result": "foxglove.Log",
    "/robot_description": "std_msgs/String",
}
META_KEYS = {"run_id", "seed", "result", "state", "started_at", "pipebolt_version"}


def read_mcap(path: Path) -> dict:
    """Everything in the file: summary, messages per topic (log_time, decoded), metadata and
    attachments."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        messages: dict[str, list] = defaultdict(list)
        for _, channel, msg in reader.iter_messages():
            assert msg.publish_time == msg.log_time
            messages[channel.topic].append((msg.log_time, json.loads(msg.data)))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a for a in reader.iter_attachments()}
    return {"summary": summary, "messages": messages, "meta": meta, "attachments": attachments}


def csv_rows(body: bytes) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(body.decode())))


def phase_changes(rows: list[dict[str, str]]) -> list[str]:
    """The phase of the first row and of every row whose phase differs from the row before."""
    phases = [r["phase"] for r in rows]
    return [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]


def ns(t: str | float) -> int:
    return round(float(t) * 1e9)


def check_contract(f: dict, rows: list[dict[str, str]], kin) -> None:
    """Channels, schemas, counts and the time range against the telemetry rows."""
    s = f["summary"]
    channels = {c.topic: c for c in s.channels.values()}
    assert set(channels) == set(SCHEMAS) == set(TOPICS)
    for topic, ch in channels.items():
        schema = s.schemas[ch.schema_id]
        assert (schema.name, schema.encoding, ch.message_encoding) == (
            SCHEMAS[topic],
            "jsonschema",
            "json",
        )
        assert json.loads(schema.data)["type"] == "object"
    counts = {channels[t].id: t for t in channels}
    by_topic = {counts[cid]: n for cid, n in s.statistics.channel_message_counts.items()}
    for topic in PER_ROW:
        assert by_topic[topic] == len(rows), topic
    assert by_topic["/phase"] == len(phase_changes(rows))
    assert [m["message"] for _, m in f["messages"]["/phase"]] == phase_changes(rows)
    assert by_topic["/result"] == by_topic["/robot_description"] == 1
    assert len(rows) / 4 <= by_topic["/tf"] <= len(rows) / 3 + 2  # ~30 Hz of 100 Hz rows
    assert by_topic["/spiral"] >= 2
    st = s.statistics
    assert (st.message_start_time, st.message_end_time) == (ns(rows[0]["t"]), ns(rows[-1]["t"]))
    # the URDF twice: the topic Foxglove's URDF layer reads, and an attachment
    urdf = kin.urdf_path.read_text()
    assert f["messages"]["/robot_description"][0][1]["data"] == urdf
    assert f["attachments"]["robot.urdf"].data.decode() == urdf
    assert set(f["meta"]["pipebolt.run"]) >= META_KEYS
    # every URDF link has a transform (the 3D panel draws the arm), and hole and task frames
    last_tf = f["messages"]["/tf"][-1][1]["transforms"]
    children = {t["child_frame_id"] for t in last_tf}
    assert children >= {*kin.frames} - {kin.base_frame} | {"hole", "task", "tool"}
    spiral = f["messages"]["/spiral"][-1][1]["entities"]
    assert {e["id"] for e in spiral} == {"planned", "travelled"}
    assert all(e["frame_id"] == "task" and len(e["lines"][0]["points"]) > 10 for e in spiral)


def tf_at(f: dict, k: int) -> tuple[int, dict[str, dict]]:
    log_time, msg = f["messages"]["/tf"][k]
    return log_time, {t["child_frame_id"]: t for t in msg["transforms"]}


def as_se3(t: dict):
    import pinocchio as pin

    q = t["rotation"]
    p = t["translation"]
    return pin.XYZQUATToSE3([p["x"], p["y"], p["z"], q["x"], q["y"], q["z"], q["w"]])


def check_tf_is_fk(f: dict, kin, q_at: dict[int, np.ndarray], tol: float) -> None:
    """A /tf message in the middle of the run: its transforms compose to Pinocchio's FK of the
    row's commanded q."""
    k = len(f["messages"]["/tf"]) // 2
    log_time, tf = tf_at(f, k)
    q = q_at[log_time]
    assert tf["flange"]["parent_frame_id"] == kin.base_frame
    oMflange = as_se3(tf["flange"])
    oMtip = oMflange * as_se3(tf[kin.sensor_frame]) * as_se3(tf[kin.tool_frame])
    for M, frame in ((oMflange, kin.flange_frame), (oMtip, kin.tool_frame)):
        want = kin.frame_pose(q, frame)
        assert np.allclose(M.translation, want.translation, atol=tol)
        assert np.allclose(M.rotation, want.rotation, atol=tol)
    upper = kin.frame_pose(q, "upper_arm_link")
    assert np.allclose(as_se3(tf["upper_arm_link"]).translation, upper.translation, atol=tol)


# ---- pipebolt demo --headless --mcap: from telemetry.csv ------------------------------------
@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demo-mcap")
    assert main(["demo", "--headless", "--mcap", "--seed", "3", "--out", str(out)]) == 0
    return out


def test_demo_writes_run_mcap_next_to_the_outputs(demo_dir, kin):
    assert {p.name for p in demo_dir.iterdir()} >= {*helpers.DEMO_OUTPUTS, "run.mcap"}
    body = (demo_dir / "telemetry.csv").read_bytes()
    rows = csv_rows(body)
    f = read_mcap(demo_dir / "run.mcap")
    check_contract(f, rows, kin)
    meta = f["meta"]["pipebolt.run"]
    summary = json.loads((demo_dir / "summary.json").read_text())
    assert (meta["run_id"], meta["seed"], meta["result"]) == ("demo", "3", summary["result"])
    # a wrench value equal to the CSV's (the same row, by time)
    i = len(rows) // 2
    t, w = f["messages"]["/wrench"][i]
    assert t == ns(rows[i]["t"])
    assert [w["force"][a] for a in "xyz"] == [float(rows[i][c]) for c in ("fx", "fy", "fz")]
    assert [w["torque"][a] for a in "xyz"] == [float(rows[i][c]) for c in ("tx", "ty", "tz")]
    wd = f["messages"]["/wrench_desired"][i][1]
    assert wd["force"]["z"] == float(rows[i]["fz_des"]) and wd["frame_id"] == "tool"
    task = f["messages"]["/task"][i][1]
    assert task["phase"] == rows[i]["phase"] and task["turns"] == float(rows[i]["turns"])
    assert task["tip"]["x"] == float(rows[i]["x"])
    nq = kin.nq
    q_at = {ns(r["t"]): np.array([float(r[f"q{j + 1}"]) for j in range(nq)]) for r in rows}
    check_tf_is_fk(f, kin, q_at, 1e-9)
    result = f["messages"]["/result"][0]
    assert result[0] == ns(rows[-1]["t"]) and result[1]["message"] == "ok"


# ---- the controller session: from the Recorder, on the writer thread ------------------------
def wait_finished(s: Session, run_id: int) -> None:
    def done():
        _, events = s.events_since(0)
        return any(e["kind"] == "run_finished" and e["run_id"] == run_id for e in events)

    assert helpers.wait_for(done, 90, every=0.02)


def test_session_writes_each_run_and_reports_a_failed_write(app, kin, tmp_path):
    with Session(app, tmp_path, speed=None, priority=False, calibrate_first=False) as s:
        s.start(seed=1)
        wait_finished(s, 1)
        path = mcap_path(tmp_path, 1)
        assert path == tmp_path / "mcap" / "run-1.mcap"
        assert helpers.wait_for(path.exists, 120)  # after run_finished, by a child process
        assert s.status()["storage"]["ok"]
        assert not list(path.parent.glob(".*.tmp"))  # written atomically, nothing left over
        # run 2's file cannot be written (a folder in its place): the record is stored anyway
        mcap_path(tmp_path, 2).mkdir()
        s.start(seed=2)
        assert helpers.wait_for(lambda: s.rig.backend.t > 0.5, 30)
        s.stop()
        wait_finished(s, 2)
        assert helpers.wait_for(lambda: not s.status()["storage"]["ok"], 120)
        storage = s.status()["storage"]
        assert "MCAP of run 2 not written" in storage["error"], storage
        assert storage["unstored_runs"] == []
        assert s.store.get_run(2)["state"] == "stopped" and s.store.telemetry_csv(2)
        assert s.state.value == "stopped"
        csv_body = s.store.telemetry_csv(1)
    rows = csv_rows(csv_body)
    f = read_mcap(path)
    check_contract(f, rows, kin)
    meta = f["meta"]["pipebolt.run"]
    assert (meta["run_id"], meta["seed"], meta["state"]) == ("1", "1", "finished")
    i = len(rows) // 3
    w = f["messages"]["/wrench"][i][1]
    assert w["force"]["z"] == pytest.approx(float(rows[i]["fz"]), rel=1e-5, abs=1e-9)
    # FK of the unrounded q the file carries: equal to Pinocchio's to rounding
    q_at = {t: np.array(m["position"]) for t, m in f["messages"]["/joint_states"]}
    check_tf_is_fk(f, kin, q_at, 1e-12)
    # the controller's task frame; the one fitted to the CSV (GET .../run.mcap) is the same
    oMtask = as_se3(tf_at(f, -1)[1]["task"])
    _, fitted = task_frame(Telemetry.from_csv(csv_body), kin)
    assert np.allclose(fitted.translation, oMtask.translation, atol=1e-5)
    assert np.allclose(fitted.rotation, oMtask.rotation, atol=1e-3)


def test_recording_switch_off_writes_no_file(app, tmp_path):
    off = app.model_copy(update={"recording": app.recording.model_copy(update={"mcap": False})})
    with Session(off, tmp_path, speed=None, priority=False, calibrate_first=False) as s:
        s.start(seed=1)
        s.stop()
        helpers.wait_for(lambda: (s.store.get_run(1) or {}).get("state") == "stopped", 10)
        wait_finished(s, 1)
    # the writer thread has ended: any MCAP write it started would still be listed
    assert s.runs.writer._children == []
    assert not (tmp_path / "mcap").exists() and not list(tmp_path.glob("mcap-job-*"))


# ---- GET /runs/{id}/run.mcap -------------------------------------------------------------------
def test_route_builds_caches_and_refuses(demo_dir, kin, tmp_path):
    body = (demo_dir / "telemetry.csv").read_bytes()
    summary = json.loads((demo_dir / "summary.json").read_text())
    with RunStore(tmp_path / "runs.sqlite", owner=True) as store:
        done = store.create_run({"seed": 3})
        store.finish_run(done, "finished", "ok", True, summary, body)
        bad = store.create_run()
        store.finish_run(bad, "finished", "ok", True, {}, b"t,phase,fx\n0.0,search,0.1\n")
        live = store.create_run()
        with make_client(FakeLink(), runstore=store, data_dir=tmp_path) as c:
            r = c.get(f"{API}/runs/{done}/run.mcap", headers=AUTH)
            assert r.status_code == 200, r.text
            assert r.headers["content-type"] == "application/octet-stream"
            assert f'filename="run-{done}.mcap"' in r.headers["content-disposition"]
            cached = mcap_path(tmp_path, done)
            assert cached.read_bytes() == r.content  # kept for the next request
            f = read_mcap(cached)
            check_contract(f, csv_rows(body), kin)
            assert f["meta"]["pipebolt.run"]["run_id"] == str(done)
            mtime = cached.stat().st_mtime_ns
            again = c.get(f"{API}/runs/{done}/run.mcap", headers=AUTH)
            assert again.content == r.content and cached.stat().st_mtime_ns == mtime
            r = c.get(f"{API}/runs/{live}/run.mcap", headers=AUTH)
            assert r.status_code == 404 and "no telemetry yet" in r.json()["detail"]
            r = c.get(f"{API}/runs/999/run.mcap", headers=AUTH)
            assert r.status_code == 404 and r.json() == {"detail": "run 999 not found"}
            r = c.get(f"{API}/runs/{bad}/run.mcap", headers=AUTH)
            assert r.status_code == 409 and "no column" in r.json()["detail"]
            r = c.get(f"{API}/runs/{done}/run.mcap")
            assert r.status_code == 401
