"""pipebolt replay: the loader (run store, CSV, MCAP give the same track), what the track
derives (task frame, located hole), the playhead on a fake clock, the frames, the CLI's errors,
and one end-to-end replay in-process whose scene shows the recorded q at a seeked time.

The recorded run is a real short simulated assembly (tests/replay_fixtures.py); its MCAP is
written here per the ISSUE10 topic contract with the `mcap` library's Writer.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import subprocess
import sys
import urllib.request

import helpers
import numpy as np
import pytest
from replay_fixtures import record_run, rows_close, urdf_joint_names, write_contract_mcap

from pipebolt.cli import main
from pipebolt.replay.load import load
from pipebolt.replay.player import Frames, Playhead, check_speed
from pipebolt.replay.track import ReplayError, located_hole, phase_spans, task_frame
from pipebolt.runstore import RunStore
from pipebolt.serve_cmd import free_port
from pipebolt.settings import resolve

ARRAYS = ("t", "wrench", "wrench_desired", "tip", "q", "spiral", "axial", "turns")


@pytest.fixture(scope="module")
def recorded(app, kin, tmp_path_factory):
    """(data dir, run id, recorder, summary, mcap path, controller's final state machine)."""
    d = tmp_path_factory.mktemp("replay")
    run_id, recorder, summary = record_run(app, kin, d)
    mcap = d / "run.mcap"
    names = urdf_joint_names(resolve(app.controller.robot.dir) / "robot.urdf")
    meta = {"run_id": run_id, "seed": 0, "result": summary["result"], "state": "finished",
            "reason": summary["reason"]}  # fmt: skip
    write_contract_mcap(mcap, recorder, names, meta)
    return d, run_id, recorder, summary, mcap


@pytest.fixture(scope="module")
def track(recorded):
    d, run_id, *_ = recorded
    return load(str(run_id), d)


@pytest.fixture(scope="module")
def frames(track, kin):
    return Frames(track, Frames.tool_orientations(track, kin))


# ---- loader ----------------------------------------------------------------------------------
def test_run_store_and_csv_file_give_the_same_track(recorded, track):
    d, run_id, recorder, summary, _ = recorded
    from_csv = load(str(d / "telemetry.csv"), d)
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(track, name), getattr(from_csv, name), name)
    np.testing.assert_array_equal(track.phase, from_csv.phase)
    assert track.info.run_id == run_id and track.info.result == summary["result"]
    assert track.info.state == "finished" and from_csv.info.run_id is None
    assert len(track) == len(recorder.array()) and track.q.shape[1] == recorder.nq


def test_mcap_gives_the_same_track_as_the_csv(recorded, track):
    d, run_id, recorder, summary, mcap = recorded
    from_mcap = load(str(mcap), d)
    assert len(from_mcap) == len(track)
    for name in ARRAYS:  # the MCAP has full precision, the CSV 6 significant digits
        assert rows_close(getattr(from_mcap, name), getattr(track, name)), name
    np.testing.assert_array_equal(from_mcap.phase, track.phase)
    assert from_mcap.info.run_id == run_id
    assert from_mcap.info.result == summary["result"] and from_mcap.info.state == "finished"
    assert from_mcap.info.reason == summary["reason"]  # "result: reason" of /result, code cut
    # the full-precision rows of the recorder itself
    data = recorder.array()
    np.testing.assert_allclose(from_mcap.t, data[:, 0], atol=1e-9)
    np.testing.assert_allclose(from_mcap.q, data[:, 17 : 17 + recorder.nq], atol=1e-12)


def test_mcap_without_extra_topics_and_with_a_topic_missing(recorded, tmp_path, app):
    d, _, recorder, _, _ = recorded
    names = urdf_joint_names(resolve(app.controller.robot.dir) / "robot.urdf")
    bare = tmp_path / "bare.mcap"
    write_contract_mcap(bare, recorder, names, {"result": "ok"}, extra_topics=False)
    t = load(str(bare), d)
    assert t.info.run_id is None and t.info.result == "ok" and len(t) == len(recorder.array())
    broken = tmp_path / "no-joints.mcap"
    write_contract_mcap(broken, recorder, names, {}, skip=("/joint_states",))
    with pytest.raises(ReplayError, match=r"not a pipebolt run, no messages on /joint_states"):
        load(str(broken), d)


def test_sources_that_are_not_runs(recorded, tmp_path):
    d, *_ = recorded
    text = tmp_path / "notes.txt"
    text.write_text("hello\n")
    with pytest.raises(ReplayError, match="not a telemetry CSV"):
        load(str(text), d)
    fake = tmp_path / "fake.mcap"
    fake.write_bytes(b"not an mcap file at all")
    with pytest.raises(ReplayError, match="not a readable MCAP file"):
        load(str(fake), d)
    header_only = tmp_path / "empty.csv"
    header_only.write_text("t,phase,fx\n")
    with pytest.raises(ReplayError, match="missing columns"):
        load(str(header_only), d)
    with pytest.raises(ReplayError, match="no such file, and not a run id"):
        load(str(tmp_path / "nothing.mcap"), d)
    with pytest.raises(ReplayError, match=r"run 999: not in .*newest runs: 1"):
        load("999", d)
    with pytest.raises(ReplayError, match="no run store at"):
        load("1", tmp_path / "empty-dir")
    with RunStore(tmp_path / "runs.sqlite") as store:
        started = store.create_run()
    with pytest.raises(ReplayError, match=f"run {started} of .*has no telemetry"):
        load(str(started), tmp_path)


# ---- what the track derives ------------------------------------------------------------------
def test_task_frame_and_located_hole_from_the_rows(recorded, track):
    summary = recorded[3]
    first, origin, rot = task_frame(track)
    assert track.phase[first] == "search" and track.phase[first - 1] == "contact"
    assert np.allclose(rot.T @ rot, np.eye(3), atol=1e-9) and np.linalg.det(rot) > 0.999
    local = np.column_stack([track.spiral, track.axial])[first:]
    fitted = origin + local @ rot.T
    assert np.abs(fitted - track.tip[first:]).max() < 5e-6  # [m]; the CSV's rounding
    i, (x, y) = located_hole(track)
    assert track.phase[i] == "hole_found"
    assert math.dist((x * 1e3, y * 1e3), summary["located_hole_mm"]) < 0.05  # [mm], 10 ms on
    names = [p for p, _, _ in phase_spans(track)]
    assert names == [p["name"] for p in summary["phases"]][: len(names)]


def test_task_frame_of_a_search_too_short_for_a_plane(track, frames):
    flat = dataclasses.replace(track, spiral=np.zeros_like(track.spiral))  # axial only: a line
    assert task_frame(flat) is None
    rot = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    first, origin, got = task_frame(flat, lambda row: rot)
    assert flat.phase[first] == "search" and np.array_equal(got, rot)
    local = np.column_stack([flat.spiral, flat.axial])[first:]
    np.testing.assert_allclose(origin, (flat.tip[first:] - local @ rot.T).mean(0))
    # the Frames fall back on the tool's orientation at the first search row
    w, x, y, z = Frames(flat, frames.tool_wxyz).at(flat.t1)["task_wxyz"]
    tool = frames.tool_wxyz[first]
    assert abs(abs(float(np.dot([w, x, y, z], tool))) - 1.0) < 1e-9  # the same rotation


# ---- playhead ----------------------------------------------------------------------------------
class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_playhead_play_pause_speed_seek():
    clock = FakeClock()
    p = Playhead(10.0, 20.0, clock=clock, start=12.0)
    assert p.time() == 12.0 and not p.playing
    clock.now += 5.0
    assert p.time() == 12.0  # paused: time stands
    p.play()
    clock.now += 1.5
    assert p.time() == pytest.approx(13.5)
    p.set_speed(4.0)  # continuous at the change, then 4 s of robot time per second
    assert p.time() == pytest.approx(13.5)
    clock.now += 0.5
    assert p.time() == pytest.approx(15.5)
    p.pause()
    clock.now += 3.0
    assert p.time() == pytest.approx(15.5) and not p.playing
    v = p.version
    p.seek(11.0)
    assert p.time() == 11.0 and p.version == v + 1 and not p.playing
    p.seek(-5.0)
    assert p.time() == 10.0  # clamped to the run
    p.seek(99.0)
    assert p.time() == 20.0
    p.set_speed(0.25)
    p.seek(12.0)
    p.play()
    clock.now += 2.0
    assert p.time() == pytest.approx(12.5)
    assert p.toggle() is False and p.toggle() is True


def test_playhead_end_pauses_or_loops():
    clock = FakeClock()
    p = Playhead(0.0, 10.0, clock=clock, start=8.0, speed=2.0)
    p.play()
    clock.now += 5.0
    assert p.time() == 10.0 and not p.playing
    v = p.version
    p.play()  # at the end: again from the start
    assert p.time() == 0.0 and p.playing and p.version == v + 1
    loop = Playhead(0.0, 10.0, clock=clock, start=8.0, loop=True)
    loop.play()
    clock.now += 3.0
    t, playing, version = loop.state()  # the wrap and its version bump seen together
    assert t == pytest.approx(1.0) and playing and version == 1


def test_speed_bounds():
    assert check_speed(8) == 8.0
    for bad in (0.0, -1.0, 100.0, math.nan):
        with pytest.raises(ReplayError, match="must be within"):
            check_speed(bad)
    with pytest.raises(ReplayError, match="must be within"):
        Playhead(0.0, 1.0, speed=0.0)


# ---- frames ----------------------------------------------------------------------------------
def test_frames_at_rows_and_between(track, frames, kin):
    i = int(np.flatnonzero(track.phase == "search")[0]) + 20
    m = frames.at(float(track.t[i]))
    assert m["q"] == track.q[i].tolist() and m["tool_position"] == track.tip[i].tolist()
    assert m["wrench"] == track.wrench[i].tolist() and m["phase"] == "search"
    assert m["state"] == "replay" and m["result"] is None and m["task_origin"] is not None
    rot = kin.frame_pose(track.q[i], kin.tool_frame).rotation
    w, x, y, z = m["tool_wxyz"]
    assert np.allclose(
        rot,
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ],
        atol=1e-9,
    )
    mid = frames.at(0.5 * float(track.t[i] + track.t[i + 1]))
    assert np.allclose(mid["q"], 0.5 * (track.q[i] + track.q[i + 1]))
    assert np.allclose(mid["wrench"], 0.5 * (track.wrench[i] + track.wrench[i + 1]))
    first = frames.at(track.t0 - 1.0)  # clamped to the first row
    assert first["q"] == track.q[0].tolist() and first["task_origin"] is None
    assert first["located_hole"] is None
    last = frames.at(track.t1)
    assert last["result"] == track.info.result and last["located_hole"] is not None


# ---- CLI -------------------------------------------------------------------------------------
def replay_cli(capsys, *args: str) -> tuple[int, str]:
    code = main(["replay", *args])
    out = capsys.readouterr()
    return code, (out.out + out.err).strip()


def test_cli_bad_input_is_one_line_and_exit_2(recorded, capsys, tmp_path):
    d, run_id, *_ = recorded
    junk = tmp_path / "junk.csv"
    junk.write_text("a,b\n1,2\n")
    cases = [
        (["999", "--data-dir", str(d)], "run 999: not in"),
        ([str(run_id), "--data-dir", str(tmp_path / "none")], "no run store at"),
        ([str(junk)], "not a telemetry CSV"),
        ([str(tmp_path / "missing.mcap")], "no such file"),
        ([str(run_id), "--data-dir", str(d), "--speed", "50"], "speed 50.0: must be within"),
        ([str(run_id), "--data-dir", str(d), "--start-s", "1e6"], "spans robot time"),
    ]
    for args, expected in cases:
        code, out = replay_cli(capsys, *args)
        assert code == 2, (args, out)
        assert len(out.splitlines()) == 1 and out.startswith("pipebolt replay: "), out
        assert expected in out, out


@pytest.mark.slow
def test_cli_serves_the_view_and_stops_on_sigterm(recorded):
    d, run_id, *_ = recorded
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipebolt.cli", "replay", str(run_id), "--data-dir", str(d),
         "--port", str(port), "--loop"],
        cwd=helpers.REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        ok = helpers.wait_for(lambda: helpers.http_status(f"http://127.0.0.1:{port}/") == 200, 60)
        assert ok, "the replay's viser page never answered"
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5) as r:
            assert b"<html" in r.read().lower()
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    assert f"replay: run {run_id} of" in out and f"127.0.0.1:{port}" in out


# ---- end to end: the scene at a seeked time --------------------------------------------------
def test_replay_scene_shows_the_recorded_q_at_a_seeked_time(app, track, frames):
    from pipebolt.replay.view import ReplayView

    urdf = resolve(app.controller.robot.dir) / "robot.urdf"
    playhead = Playhead(track.t0, track.t1, start=track.t0)
    replay = ReplayView(track, frames, playhead, config=app.controller, urdf_path=urdf, port=0)
    try:
        view, scene = replay.view, replay.view.scene
        i = int(np.flatnonzero(track.phase == "screw_in")[0]) + 10
        t = float(track.t[i])
        expected = track.q[i][scene._q_index]  # yourdfpy's joint order
        playhead.seek(t)  # paused: the scene stops at row i
        helpers.wait_for(lambda: np.allclose(scene.urdf._urdf.cfg, expected, atol=1e-12), 10)
        helpers.wait_for(lambda: "screw_in" in view.status_text, 5)
        cfg = np.array(scene.urdf._urdf.cfg)  # yourdfpy's configuration
        np.testing.assert_allclose(cfg, expected, atol=1e-12)
        np.testing.assert_allclose(scene.tcp.position, track.tip[i], atol=1e-12)
        assert "phase** `screw_in`" in view.status_text
        assert view.path.chunks, "the travelled path up to the seek was not rebuilt"
        assert replay.panel.slider.value == pytest.approx(t, abs=0.01)
        assert "`screw_in`" in replay.panel.readout.content
        # the per-browser panel has no command buttons: no controller behind a replay
        panel = view.attach_panel(view.server.gui)
        assert panel.buttons == {}
        # playing moves the arm on from row i
        playhead.set_speed(2.0)
        playhead.play()
        moved = helpers.wait_for(lambda: not np.allclose(scene.urdf._urdf.cfg, cfg, atol=1e-9), 10)
        assert moved and playhead.time() > t
        playhead.pause()
    finally:
        replay.stop()
