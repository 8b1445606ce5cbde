"""The fault matrix (issue 9 part 5, docs/safety.md): every row injected, detected and brought to
its safe state, with its run record intact. The simulator rows run headless at full speed; the
figures themselves are measured by bench/bench_faults.py."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest
from fault_matrix import (
    ROWS,
    SIM_ROWS,
    controller_killed,
    fault_app,
    gains_cases,
    judge_record,
    run_sim_row,
    server_killed,
    session_record,
    store_unwritable,
)
from fault_station import (
    LINK_TIMEOUT_S,
    credentials_cases,
    credentials_while_running,
    good_tokens,
    link_lost,
    serve_refuses,
)

from backends.sim.injection import INJECTED
from controller.errors import ConfigError
from pipebolt.rig import build_rig, give_true_payload, step
from pipebolt.session import Session
from pipebolt.start_args import parse_start_args, run_config

SAFE = {  # row -> (result code, action)
    "sensor stale": ("sensor_fault", "hold"),
    "sensor NaN": ("sensor_fault", "hold"),
    "sensor saturated": ("sensor_fault", "hold"),
    "sensor spike": ("force_limit", "abort-retract"),
    "joint tracking error": ("tracking_error", "hold"),
    "loop stall 50 ms": ("loop_stall", "hold"),
}


@pytest.mark.parametrize("name", list(SIM_ROWS))
def test_sim_fault_is_detected_and_made_safe(app, kin, name):
    fault = SIM_ROWS[name][0]
    fig = run_sim_row(app, kin, fault, window_s=0.3)
    result, action = SAFE[name]
    assert fig.detected, fig
    assert (fig.result, fig.action) == (result, action), fig.reason
    assert 0.0 <= fig.detection_ms < 600.0
    if action == "hold":  # the arm stays where it was (servo settling only)
        assert fig.motion_mm < 0.05 and fig.joint_rad < 1e-3
    else:  # the retract moves away from the plate, never into it
        assert fig.into_plate_mm < 0.1 and fig.motion_mm > 1.0


def test_detection_times_follow_the_limits(app, kin):
    """Stale: after sensor_timeout_s; NaN, saturated, spike: in the cycle they arrive; the
    loop stall: in the first cycle after it."""
    s = app.controller.safety
    assert run_sim_row(app, kin, "sensor_stale", window_s=0.0).detection_ms == pytest.approx(
        s.sensor_timeout_s * 1e3, abs=1.5
    )
    for fault in ("sensor_nan", "sensor_saturated", "sensor_spike"):
        assert run_sim_row(app, kin, fault, window_s=0.0).detection_ms == pytest.approx(0, abs=0.5)
    stall = app.sim.faults.stall_s
    fig = run_sim_row(app, kin, "loop_stall", window_s=0.0)
    assert fig.detection_ms == pytest.approx(stall * 1e3, abs=1.5)


def test_tracking_error_code_is_reached_by_a_stuck_drive(app, kin):
    """The drive stops following: the joint check alone never sees it (the IK steps from the
    measured joints, at most ik.max_step_rad a cycle); the tool check does."""
    fig = run_sim_row(app, kin, "tracking_error", window_s=0.0)
    assert fig.result == "tracking_error" and "a drive is not following" in fig.reason


def test_nan_never_reaches_the_filter_or_the_command(app, kin):
    rig = build_rig(fault_app(app, "sensor_nan", fault_at="contact", fault_delay_s=0.1), kin=kin)
    give_true_payload(rig)
    rig.cycle.start_assembly()
    while rig.backend.t < 15 and not rig.cycle.sm.finished:
        step(rig)
    for _ in range(50):  # and it holds on
        step(rig)
    assert rig.cycle.sm.result.value == "sensor_fault"
    assert np.isfinite(rig.cycle.wrench_tool).all() and np.isfinite(rig.cycle.q_cmd).all()


def test_spike_below_the_cap_is_filtered_and_the_run_goes_on(app, kin):
    fig = run_sim_row(app, kin, "sensor_spike", window_s=0.0, limit_s=8.0, spike_N=20.0)
    assert not fig.detected  # 20 N on top of the 5 N contact force: under the 40 N cap


def test_fault_off_by_default_and_trigger_phase(app, kin):
    assert build_rig(app, record=False, kin=kin).backend.injection is None
    rig = build_rig(fault_app(app, "sensor_stale", fault_at="contact"), record=False, kin=kin)
    give_true_payload(rig)
    rig.cycle.start_assembly()
    inj = rig.backend.injection
    while rig.cycle.sm.phase.value != "contact":
        assert math.isinf(inj.t_on)
        step(rig)
    assert inj.t_on == pytest.approx(rig.backend.t + 0.5, abs=1.5e-3)  # the step that entered


@pytest.mark.parametrize("fault", INJECTED)
def test_start_argument_injects_it(app, fault):
    start = parse_start_args({"fault": fault, "fault_at": "contact", "fault_delay_s": 0.2})
    run_app, _ = run_config(app, start, backend="sim", next_seed=1)
    f = run_app.sim.faults
    assert getattr(f, fault) and f.fault_at == "contact" and f.fault_delay_s == 0.2


def test_record_of_a_held_run_is_intact(app, tmp_path):
    """Through the session: the run is filed as fault with its result, summary and
    telemetry up to the event, and the session is in fault (reset needed)."""
    got = session_record(app, tmp_path, {"fault": "sensor_nan"})
    intact, text = judge_record(got, "sensor_fault")
    assert intact, text
    assert got["record"]["state"] == "fault" and got["status"]["state"] == "fault"
    assert "not finite" in got["status"]["fault"]["reason"]


def test_every_row_is_registered_with_its_text():
    assert set(SIM_ROWS) <= set(ROWS)
    for r in ROWS.values():
        assert r.injected and r.detection and r.safe_state and r.kind in ("sim", "process", "vbus")


@pytest.mark.skipif(os.geteuid() != 0, reason="mounts a small tmpfs to fill (root only)")
def test_full_disk_mid_run_loses_nothing(app, tmp_path, caplog):
    """The disk fills right after a run starts: the loop runs on, status and the log say so,
    and the record is stored once there is room again."""
    fig = store_unwritable(app, tmp_path / "data", complete=False)
    assert fig.detected and "No space left on device" in fig.reason
    assert fig.extra["unstored"] == [1] and fig.extra["state_during"] == "stopped"
    assert fig.record_intact, fig.record
    # the log names the error and its end: "recorded after all" when the store itself had
    # failed, "writable again" when only the checkpoints had (the run ended after the room came
    # back: a race of the writer's schedule against the disk, either is right)
    assert "run store:" in caplog.text
    assert "recorded after all" in caplog.text or "writable again" in caplog.text


# ---- the process rows ---------------------------------------------------------------------------
GAINS_CASES = ["garbage", "truncated", "one bad value", "unstable", "wrong shape"]


@pytest.mark.parametrize("case", GAINS_CASES)
def test_corrupt_gains_file_refuses_the_session_whole(app, tmp_path, case):
    (tmp_path / "gains.json").write_bytes(gains_cases(app)[case])
    with pytest.raises(ConfigError, match=r"gains\.json: saved gains are invalid: .*Nothing was"):
        Session(app, tmp_path, speed=None, priority=False)
    assert not (tmp_path / "runs.sqlite").exists()  # refused before anything else was made


def test_corrupt_gains_file_stops_the_controller_process(app, tmp_path):
    (tmp_path / "gains.json").write_bytes(gains_cases(app)["one bad value"])
    cmd = [sys.executable, "-m", "pipebolt.controller_process", "--data-dir", str(tmp_path)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and '"ready"' not in r.stdout
    assert "mass[2] (z) = -1.0 kg: must be finite and > 0" in r.stderr


def test_controller_kill9_mid_run_is_filed_interrupted(tmp_path):
    fig = controller_killed(tmp_path / "data")
    assert fig.extra["state_before"] == "running" and fig.result == "interrupted"
    assert fig.record_intact, fig.record  # the partial CSV, at most a checkpoint short


def test_server_kill9_mid_run_stops_and_records(tmp_path):
    fig = server_killed(tmp_path / "data", after_s=3.0)
    assert fig.detected and fig.result == "stopped"
    assert fig.record_intact, fig.record


@pytest.mark.parametrize("case", ["garbage", "truncated", "bad role", "missing hash"])
def test_corrupt_credentials_file_refuses_to_start(tmp_path, case):
    """`pipebolt serve` on each corrupt tokens.json: exit 2, one line naming the file, what is
    wrong and what is allowed; the controller never started (the bench runs every case)."""
    (tmp_path / "good").mkdir()
    (tmp_path / "tokens.json").write_bytes(credentials_cases(good_tokens(tmp_path / "good"))[case])
    got = serve_refuses(tmp_path)
    assert got["code"] == 2 and len(got["lines"]) == 1, got
    assert str(tmp_path / "tokens.json") in got["lines"][0] and "allowed" in got["lines"][0]
    assert "controller ready" not in got["stdout"] and not (tmp_path / "runs.sqlite").exists()


def test_wrong_types_and_shape_in_the_credentials_file_are_named(tmp_path):
    from pipebolt.tokens_file import TokensFileError, parse

    cases = credentials_cases(good_tokens(tmp_path))
    with pytest.raises(TokensFileError, match=r"tokens\[0\]: n = '16384': allowed: an integer"):
        parse(tmp_path / "tokens.json", cases["wrong types"].decode())
    with pytest.raises(TokensFileError, match=r"'tokens' is not a list"):
        parse(tmp_path / "tokens.json", cases["wrong shape"].decode())


@pytest.mark.slow
def test_credentials_turning_corrupt_while_serving_keep_the_last_good_set(tmp_path):
    live = credentials_while_running(tmp_path)
    assert live["kept"], live
    assert live["problem"].startswith(str(tmp_path / "running" / "tokens.json") + ": not JSON")


@pytest.mark.slow
@pytest.mark.parametrize("action", ["hold", "retract"])
def test_operator_link_lost_takes_its_action_and_keeps_the_record(app, tmp_path, action):
    """A run of `pipebolt serve` in its calibration (the arm moving), its only renewer killed:
    the trip within link_timeout_s + 100 ms of the last renewal, the action taken, the arm
    still (hold) and the record with its link event (the bench: the same in the search)."""
    fig = link_lost(app, tmp_path, action, phase="calibrate")
    assert fig.detected, fig
    assert LINK_TIMEOUT_S * 1e3 < fig.detection_ms <= (LINK_TIMEOUT_S + 0.1) * 1e3, fig.extra
    assert fig.record_intact, fig.record
    if action == "hold":
        assert fig.action == "hold (paused)" and fig.extra["state_after"] == "paused"
        # the arm was moving at ~0.13 m/s: it stops within the cycle after (servo settling)
        assert fig.extra["samples_after"] > 10 and fig.motion_mm < 0.2, fig
    else:
        # in the calibration the run ends at once, holding in free space (its telemetry ends
        # there too: no motion to measure); in the search (the bench) it retracts
        assert fig.result == "link_lost" and fig.action == "abort-retract"
        assert fig.into_plate_mm is None or fig.into_plate_mm < 0.1


def test_binary_garbage_while_running_keeps_the_last_good_set(tmp_path):
    """Was: a UnicodeDecodeError out of the reload (a 500 on every request, a traceback at
    start); now the same `file: not text ...: allowed` problem as any corrupt file."""
    from server.credentials import Credentials

    good_tokens(tmp_path)
    creds = Credentials(tmp_path / "tokens.json")
    (tmp_path / "tokens.json").write_bytes(b"\x00\xffnot json")
    who = creds.verify("vic-token-0123456789abcdef")
    assert who is not None and who.name == "vic"
    assert creds.problem.startswith(f"{tmp_path / 'tokens.json'}: not text (byte 0xff")
