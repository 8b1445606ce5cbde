"""The fault matrix of issue 9: its rows, how each is injected and measured.

A row is a function registered in `ROWS` with `@row(...)`; it returns a `Figures`. The
simulator rows step a headless Rig at full speed (every cycle seen: detection time, action,
motion after detection) and, with record=True, run the same fault through an in-process
Session to check its run record. The process rows start the controller process or
`pipebolt serve`; the virtual-bus rows need root (tests/helpers.Bus).

bench/bench_faults.py runs every row and writes docs/safety.md; tests/test_fault_matrix.py
asserts on them. The remote station's rows (corrupt credentials file, operator link lost) are
in fault_station.py, imported here.
Harness code, like helpers.py: not in the pipebolt package.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controller.assembly import Phase, Result
from pipebolt.rig import Rig, build_rig, give_true_payload, step
from pipebolt.run_writer import CHECKPOINT_S
from pipebolt.runs import HOLD_RESULTS
from pipebolt.settings import AppConfig, with_updates

RETREAT = (Phase.SCREW_OUT, Phase.RETRACT)  # an abort backs out of the thread, then retracts


@dataclass
class Figures:
    """One row's measurement. Times in ms, motion in mm and rad; None: not applicable."""

    detected: bool
    detection_ms: float | None = None  # injection -> the cycle that detects it
    action: str = ""  # hold | abort-retract | stop | refuse to start | ...
    result: str = ""  # the run's result code
    reason: str = ""
    motion_mm: float | None = None  # max tool displacement after detection
    into_plate_mm: float | None = None  # ... of it towards the plate (along -hole normal)
    joint_rad: float | None = None  # max joint motion after detection
    record: str = ""  # what the run record holds
    record_intact: bool | None = None
    note: str = ""
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Row:
    name: str
    kind: str  # sim | process | vbus
    injected: str  # how the fault is made
    detection: str  # what detects it
    safe_state: str  # the state the arm is brought to, and why
    run: Callable[..., Figures]
    pending: str = ""  # a row still to be filled by another part: who, and what


ROWS: dict[str, Row] = {}


def row(name: str, kind: str, *, injected: str, detection: str, safe_state: str, pending=""):
    """Register a row function `fn(ctx) -> Figures` (ctx: a dict with app, kin, tmp, quick)."""

    def register(fn: Callable[..., Figures]) -> Callable[..., Figures]:
        ROWS[name] = Row(name, kind, injected, detection, safe_state, fn, pending)
        return fn

    return register


# ---- the simulator rows -------------------------------------------------------------------------
def fault_app(app: AppConfig, fault: str, **faults) -> AppConfig:
    """`app` with the simulator fault `fault` on (and other sim.faults fields)."""
    sim = with_updates(app.sim, {"faults": {fault: True, **faults}})
    return app.model_copy(update={"sim": sim})


def action_of(rig: Rig) -> str:
    sm = rig.cycle.sm
    if sm.result in HOLD_RESULTS:
        return "hold"
    if sm.phase in RETREAT or sm.result not in (Result.NONE, Result.OK):
        return "abort-retract"
    return "continue"


def run_sim_row(
    app: AppConfig,
    kin,
    fault: str,
    *,
    window_s: float = 0.5,
    limit_s: float = 20.0,
    baseline: bool = False,
    **faults,
) -> Figures:
    """Assemble on a fresh simulated cell (true payload given: no calibration) with `fault`
    injected; detection = the first cycle with a cycle fault or a result; then `window_s` more
    of stepping to measure the motion after it (baseline: also the same window of the run
    without the fault)."""
    rig = build_rig(fault_app(app, fault, **faults), record=False, kin=kin)
    give_true_payload(rig)
    rig.cycle.start_assembly()
    inj = rig.backend.injection
    cyc, sim = rig.cycle, rig.backend
    n = np.asarray(app.controller.task.hole_normal_base, dtype=float)
    n /= np.linalg.norm(n)
    t_end = limit_s
    det = None
    while sim.t < t_end:
        step(rig)
        if det is None and (cyc.fault or cyc.sm.result != Result.NONE):
            det = (cyc.t, cyc.oMtool.translation.copy(), sim.joints.q.copy())
            t_end = cyc.t + window_s
            step(rig)  # the action shows in the phase of the cycle after
            action, result = action_of(rig), cyc.sm.result.value
            reason = cyc.sm.reason or cyc.fault
            moved, into, dq = 0.0, 0.0, 0.0
        elif det is not None:
            d = cyc.oMtool.translation - det[1]
            moved = max(moved, float(np.linalg.norm(d)))
            into = max(into, float(-d.dot(n)))
            dq = max(dq, float(np.abs(sim.joints.q - det[2]).max()))
    if det is None:
        return Figures(False, result=cyc.sm.result.value, reason=cyc.sm.reason, note="missed")
    base = unfaulted_motion(app, kin, det[0], window_s) if baseline else None
    return Figures(
        True,
        detection_ms=round((det[0] - inj.t_on) * 1e3, 3) + 0.0,  # t is a sum of dt: +-1e-10
        action=action,
        result=result,
        reason=reason,
        motion_mm=moved * 1e3,
        into_plate_mm=into * 1e3,
        joint_rad=dq,
        extra={"t_on": inj.t_on, "t_detect": det[0], "unfaulted_motion_mm": base},
    )


def unfaulted_motion(app: AppConfig, kin, t0: float, window_s: float) -> float:
    """The tool's largest displacement over [t0, t0 + window_s] in the same run without the
    fault [mm]: what the arm would have moved had nothing happened (the bench's baseline)."""
    rig = build_rig(app, record=False, kin=kin)
    give_true_payload(rig)
    rig.cycle.start_assembly()
    while rig.backend.t < t0 - 1e-9 and not rig.cycle.sm.finished:
        step(rig)
    p0, moved = rig.cycle.oMtool.translation.copy(), 0.0
    while rig.backend.t < t0 + window_s and not rig.cycle.sm.finished:
        step(rig)
        moved = max(moved, float(np.linalg.norm(rig.cycle.oMtool.translation - p0)))
    return moved * 1e3


def session_record(app: AppConfig, tmp: Path, start: dict, timeout_s: float = 600.0) -> dict:
    """Run `start` through an in-process Session at full speed until the run is recorded;
    returns the record, its telemetry rows and the session's final state."""
    from pipebolt.session import Session

    with Session(app, tmp, speed=None, priority=False) as s:
        run_id = s.start(**start)["run_id"]
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            rec = s.store.get_run(run_id)
            if rec is not None and rec["state"] != "running":
                break
            time.sleep(0.05)
        status = s.status()
        rec = s.store.get_run(run_id)
        csv_bytes = s.store.telemetry_csv(run_id)
    rows = list(csv.DictReader(io.StringIO(csv_bytes.decode()))) if csv_bytes else []
    return {"record": rec, "rows": rows, "status": status}


def judge_record(got: dict, result: str, gap_s: float = 0.0) -> tuple[bool, str]:
    """Intact: the result code in the row and its summary, and telemetry rows up to the
    event (the end of the assembly: phase `done` in the summary; one CSV row is 10 cycles;
    gap_s: cycles that did not run just before it, a loop stall)."""
    rec, rows = got["record"], got["rows"]
    if rec is None:
        return False, "no record"
    summary = rec["summary"]
    last_t = float(rows[-1]["t"]) if rows else math.nan
    ok = rec["result"] == result and summary.get("result") == result and len(rows) > 0
    done = [p["t_start"] for p in summary.get("phases", []) if p["name"] == "done"]
    ok = ok and bool(done) and last_t >= done[0] - 0.011 - gap_s
    text = (
        f"{rec['state']}, result {rec['result']}, summary with {len(summary)} fields, "
        f"{len(rows)} CSV rows to t = {last_t:.2f} s"
    )
    return ok, text


def sim_row(fault: str, expect: str):
    """The row function of a simulator fault (record: also through a Session)."""

    def run(ctx) -> Figures:
        fig = run_sim_row(ctx["app"], ctx["kin"], fault, baseline=True)
        if ctx.get("record", True):
            got = session_record(ctx["app"], ctx["tmp"] / fault, {"fault": fault})
            gap = ctx["app"].sim.faults.stall_s if fault == "loop_stall" else 0.0
            fig.record_intact, fig.record = judge_record(got, expect, gap)
            fig.extra["status_state"] = got["status"]["state"]
        return fig

    return run


SIM_ROWS = {
    # name: (fault, expected result, injected, detection, safe state)
    "sensor stale": (
        "sensor_stale",
        "sensor_fault",
        "the F/T sample stops updating 0.5 s into the search",
        "SafetyMonitor.check_sensor: no fresh sample for sensor_timeout_s (20 ms)",
        "hold: the last command is kept; without a force reading neither the search nor a "
        "force-controlled retract can be trusted",
    ),
    "sensor NaN": (
        "sensor_nan",
        "sensor_fault",
        "fz reads NaN from 0.5 s into the search",
        "SafetyMonitor.check_reading: a non-finite compensated reading, in the cycle it "
        "arrives (it never reaches the filter)",
        "hold: the sensor cannot be trusted (was: force_limit abort with a NaN-poisoned filter, "
        "a NaN joint command and a backend fault)",
    ),
    "sensor saturated": (
        "sensor_saturated",
        "sensor_fault",
        "fz reads its range (500 N, SI-500-20) and the status flags range exceeded",
        "the backend's sensor status (Measurement.ok False; the Axia80's bit 30 on EtherCAT)",
        "hold: a clipped reading says nothing about the real force",
    ),
    "sensor spike": (
        "sensor_spike",
        "force_limit",
        "one sample of +300 N on fz 0.5 s into the search",
        "SafetyMonitor.check_wrench on the unfiltered compensated reading: the first sample "
        "above the 40 N cap",
        "abort-retract: a cap violation is never debounced (docs/safety.md, 'spikes')",
    ),
    "joint tracking error": (
        "tracking_error",
        "tracking_error",
        "drive 1 (base) stops following 0.5 s into the search",
        "SafetyMonitor.check_tool: the tool more than max_tool_error_m (2 mm) from the last "
        "commanded pose",
        "hold: a drive that does not follow cannot carry out a retract either",
    ),
    "loop stall 50 ms": (
        "loop_stall",
        "loop_stall",
        "the control loop misses 50 cycles 0.5 s into the search (the drives hold the last "
        "command; the plant runs on)",
        "ControlCycle: more than max_cycle_gap_s (20 ms) since the previous cycle (robot time; "
        "on a real-time backend the wall time the rig measures)",
        "hold: the command was computed for a world 50 ms older; report, operator resets",
    ),
}

for _name, (_fault, _expect, _inj, _det, _safe) in SIM_ROWS.items():
    row(_name, "sim", injected=_inj, detection=_det, safe_state=_safe)(sim_row(_fault, _expect))


# ---- the process rows ---------------------------------------------------------------------------
@contextlib.contextmanager
def small_disk(path: Path, size: str = "16m"):
    """A tmpfs of `size` mounted on `path` (root only): a disk that can be filled."""
    path.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], check=True)
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def fill(path: Path) -> Path:
    """Fill the file system of `path` with one file until it is full (ENOSPC)."""
    f = path / "filler"
    chunk = b"\0" * (1 << 16)
    with open(f, "wb") as fh:
        try:
            while True:
                fh.write(chunk)
                fh.flush()
        except OSError:
            pass
    return f


def wait_until(pred, timeout_s: float, period_s: float = 0.02):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        time.sleep(period_s)
    return pred()


def store_unwritable(app: AppConfig, data: Path, complete: bool = True) -> Figures:
    """A run through the Session whose store becomes unwritable right after it starts (the
    disk fills up), then writable again once the run has ended (complete: it runs to its
    end; else it is stopped once the error shows)."""
    from pipebolt.session import Session

    with small_disk(data), Session(app, data, speed=None, priority=False) as s:
        run_id = s.start()["run_id"]
        t0 = time.monotonic()
        filler = fill(data)
        seen = wait_until(lambda: not s.status()["storage"]["ok"], 30.0)
        detect_ms = (time.monotonic() - t0) * 1e3
        error = s.status()["storage"]["error"]
        if not complete:
            s.wait_stop_applied(s.stop(), 2.0)
        wait_until(lambda: s.runs.active is None and s.state != "calibrating", 300.0)
        wait_until(lambda: s.status()["storage"]["unstored_runs"], 5.0)
        unstored = s.status()["storage"]["unstored_runs"]
        state_during = s.state.value
        filler.unlink()
        t1 = time.monotonic()
        wait_until(lambda: s.status()["storage"]["ok"], 30.0)
        recover_ms = (time.monotonic() - t1) * 1e3
        rec = s.store.get_run(run_id)
        telemetry = s.store.telemetry_csv(run_id)
        rows = list(csv.DictReader(io.StringIO(telemetry.decode()))) if telemetry else []
    intact = rec is not None and rec["state"] != "running" and len(rows) > 10
    return Figures(
        bool(seen),
        detection_ms=detect_ms,
        action="continue; the record waits in memory"
        if complete
        else "continue, then stopped by the test; the record waits in memory",
        result=rec["result"] if rec else "",
        reason=error or "",
        record=f"{rec['state'] if rec else 'none'}, {len(rows)} CSV rows, stored "
        f"{recover_ms:.0f} ms after the disk came back (unstored meanwhile: {unstored})",
        record_intact=intact,
        extra={"state_during": state_during, "unstored": unstored, "recover_ms": recover_ms},
    )


@row(
    "run store unwritable (disk full)",
    "process",
    injected="the data dir's file system (a 16 MB tmpfs) fills up right after the run starts",
    detection="the writer thread: a failed checkpoint or store; GET /status `storage`, "
    "the storage_error event, one log line per new error",
    safe_state="the run goes on (the loop does no I/O); a finished run waits in memory and "
    "is stored when the disk is back",
)
def _store_full(ctx) -> Figures:
    return store_unwritable(ctx["app"], ctx["tmp"] / "full", complete=not ctx.get("quick"))


def _csv_rows(data: bytes | None) -> list[dict]:
    return list(csv.DictReader(io.StringIO(data.decode()))) if data else []


def controller_killed(data: Path, speed: float = 2.0, kill_after_s: float = 3.5) -> Figures:
    """kill -9 of the controller process mid-run, then a restart on the same data dir."""
    from helpers import start_controller

    from pipebolt.link import request_sync
    from pipebolt.runstore import RunStore

    args = ("--speed", str(speed), "--log-level", "warning")
    proc, url = start_controller(data, *args)
    try:
        run_id = request_sync(url, "start", {}, timeout=10.0)["data"]["run_id"]
        time.sleep(kill_after_s)
        t_kill = request_sync(url, "telemetry", timeout=2.0)["data"]["t"]
    finally:
        proc.kill()  # SIGKILL: no handler, no record written
        proc.wait()
    with RunStore(data / "runs.sqlite") as store:  # a reader, as the server is
        before = store.get_run(run_id)
    partial = RunStore.partial_path(store, run_id)
    partial_rows = len(_csv_rows(partial.read_bytes())) if partial.exists() else 0
    t0 = time.monotonic()
    proc, url = start_controller(data, *args)  # the restart files the run
    filed_ms = (time.monotonic() - t0) * 1e3
    proc.terminate()
    proc.wait(20)
    with RunStore(data / "runs.sqlite") as store:
        rec = store.get_run(run_id)
        rows = _csv_rows(store.telemetry_csv(run_id))
    last_t = float(rows[-1]["t"]) if rows else math.nan
    lost_s = t_kill - last_t
    intact = (
        before["state"] == "running"
        and rec["state"] == "interrupted"
        and rec["result"] == "interrupted"
        and len(rows) == partial_rows > 0
        and 0 <= lost_s <= (CHECKPOINT_S + 0.5) * speed  # + a loaded machine's delays
        and not partial.exists()
    )
    return Figures(
        True,
        detection_ms=filed_ms,
        action="none in the process (EtherCAT: the SM watchdog)",
        result=rec["result"],
        record=f"{rec['state']}, {len(rows)} CSV rows to t = {last_t:.2f} s, killed at "
        f"t = {t_kill:.2f} s (robot time at speed {speed:g}: {lost_s:.2f} s lost, the "
        f"checkpoint period is {CHECKPOINT_S:g} s of wall time)",
        record_intact=intact,
        note="detection = the restarted process's start-up (imports, kernels) until the run "
        "is filed: machine-load dependent",
        extra={"lost_s": lost_s, "rows": len(rows), "state_before": before["state"]},
    )


@row(
    "controller killed (kill -9)",
    "process",
    injected="SIGKILL to the controller process 3.5 s into a run (speed 2), then a restart",
    detection="the restarted controller (RunStore owner): rows left `running` are filed "
    "`interrupted` with the partial CSV checkpointed every CHECKPOINT_S",
    safe_state="no process left to act: on hardware the slaves' SM watchdog stops the drives "
    "(the EtherCAT row 'controller killed on the bus')",
)
def _controller_killed(ctx) -> Figures:
    return controller_killed(ctx["tmp"] / "kill9")


def server_killed(data: Path, after_s: float = 4.0) -> Figures:
    """kill -9 of `pipebolt serve` (the server process, the controller's parent) mid-run."""
    import os
    import signal

    from helpers import Served, api_json, children

    from pipebolt.runstore import RunStore

    data.mkdir(parents=True, exist_ok=True)
    srv = Served(data, "fault-matrix-token-0123", timeout=240.0)  # a loaded CI box
    try:
        ctl_pid = srv.controller_pid
        view_pids = children(srv.proc.pid, b"server.view_host")  # the 3D view's process
        status, body = api_json("POST", srv.api + "/start", srv.token, {})
        assert status == 200, body
        run_id = body["data"]["run_id"]
        time.sleep(after_s)
        t_kill = time.monotonic()
        os.kill(srv.proc.pid, signal.SIGKILL)  # the server only: its child must notice
        srv.proc.wait()
        gone = wait_until(lambda: not _alive(ctl_pid), 20.0)
        exit_ms = (time.monotonic() - t_kill) * 1e3
        view_gone = wait_until(lambda: not any(_alive(pid) for pid in view_pids), 20.0)
        view_exit_ms = (time.monotonic() - t_kill) * 1e3
    finally:
        srv.close()
    with RunStore(data / "runs.sqlite") as store:
        rec = store.get_run(run_id)
        rows = _csv_rows(store.telemetry_csv(run_id))
    summary = rec["summary"]
    last_t = float(rows[-1]["t"]) if rows else math.nan
    wall_s = summary.get("wall_time_s") or math.nan  # start() -> the end of the run
    stop_ms = (wall_s - after_s) * 1e3  # roughly: the start request took a little
    intact = rec["state"] == "stopped" and len(rows) > 0 and summary.get("result") == "stopped"
    return Figures(
        bool(gone) and bool(view_gone) and len(view_pids) == 1,
        detection_ms=stop_ms,
        action="stop (hold), record, exit",
        result=rec["result"],
        record=f"{rec['state']}, {len(rows)} CSV rows to t = {last_t:.2f} s; the controller "
        f"exited {exit_ms:.0f} ms after the kill, the 3D view's process by {view_exit_ms:.0f} ms",
        record_intact=intact,
        note="detection = the run's end (summary wall time) - the kill, +- the start request",
        extra={"exit_ms": exit_ms, "view_exit_ms": view_exit_ms},
    )


def _alive(pid: int | None) -> bool:
    import os

    if pid is None:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with contextlib.suppress(OSError):  # a zombie is gone for us
        if Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z":
            return False
    return True


@row(
    "server killed (kill -9)",
    "process",
    injected="SIGKILL to `pipebolt serve` 4 s into a run; the controller is its child",
    detection="the controller's parent watch (--exit-with-parent, every 0.5 s): re-parented",
    safe_state="stop (hold), the run filed `stopped` with its telemetry, the controller exits "
    "(nobody could stop it any more), and so does the 3D view's process (its channel closed). "
    "A controller whose link client just goes away keeps "
    "going: the lease watchdog's row ('operator link lost') covers that",
)
def _server_killed(ctx) -> Figures:
    return server_killed(ctx["tmp"] / "serve")


def gains_cases(app: AppConfig) -> dict[str, bytes]:
    """Corrupt gains.json files: not JSON, cut short, one bad value, unstable, wrong shape."""
    g = app.controller.gains.model_dump()
    good = json.dumps(g)
    return {
        "garbage": b"\x00\xffnot json",
        "truncated": good[: len(good) // 2].encode(),
        "one bad value": json.dumps({**g, "mass": [2.0, 2.0, -1.0, 0.01, 0.01, 0.002]}).encode(),
        "unstable": json.dumps({**g, "mass": [1e-6] * 6}).encode(),
        "wrong shape": json.dumps({**g, "damping": [400.0] * 5}).encode(),
    }


def corrupt_gains(app: AppConfig, tmp: Path) -> Figures:
    """The controller process started on a data dir with each corrupt gains.json."""
    import subprocess
    import sys

    from helpers import REPO

    out, ms = [], []
    for name, data in gains_cases(app).items():
        d = tmp / name.replace(" ", "_")
        d.mkdir(parents=True, exist_ok=True)
        (d / "gains.json").write_bytes(data)
        t0 = time.monotonic()
        cmd = [sys.executable, "-m", "pipebolt.controller_process", "--data-dir", str(d)]
        r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
        ms.append((time.monotonic() - t0) * 1e3)
        err = r.stderr
        named = "gains.json: saved gains are invalid" in err and "Nothing was applied" in err
        out.append((name, r.returncode, named and '"ready"' not in r.stdout))
    refused = all(code == 2 and ok for _, code, ok in out)
    return Figures(
        refused,
        detection_ms=float(np.median(ms)),
        action="refuse to start (exit 2), the file and the bad field named",
        result="exit 2",
        reason="; ".join(f"{n}: exit {c}" for n, c, _ in out),
        record="no run: nothing started, nothing applied",
        record_intact=refused,
        note="detection = process start to exit (median of the cases, imports included)",
    )


@row(
    "corrupt gains file at start",
    "process",
    injected="gains.json not JSON, cut short, with one bad value, unstable at dt, wrong shape",
    detection="GainsFile.load at start: the whole set validated (GainsConfig) and checked for "
    "stability before any of it is applied",
    safe_state="refuse to start, naming the file and the field: never half a gain set, never a "
    "silent fallback to the configured gains (an engineer chose these)",
)
def _corrupt_gains(ctx) -> Figures:
    return corrupt_gains(ctx["app"], ctx["tmp"] / "gains")


import fault_station  # noqa: E402, F401  (the station rows: credentials, operator link)


# ---- the virtual-bus rows (root) ----------------------------------------------------------------
def realtime():
    """helpers.realtime (imported here when used, as the other helpers of this module are)."""
    from helpers import realtime as helpers_realtime

    return helpers_realtime()


class BusCell:
    """One virtual bus and its EtherCAT backend, calibrated once; each row assembles from
    where the arm is, injects 0.5 s into the search, measures, clears and recovers."""

    def __init__(self, app: AppConfig, kin):
        from helpers import Bus, shared_box_config

        from pipebolt.backend_factory import make_backend
        from pipebolt.rig import calibrate

        self.app, self.kin = app, kin
        self.bus = Bus("faults")
        try:
            with realtime():
                self.backend = make_backend(
                    app,
                    "ethercat",
                    kin=kin,
                    ifname=self.bus.ifname,
                    config_path=shared_box_config(),
                )
                rig = build_rig(app, record=False, kin=kin, backend=self.backend)
                calibrate(rig)
            if rig.cycle.fault:
                raise RuntimeError(f"calibration over the bus failed: {rig.cycle.fault}")
            self.payload = rig.cycle.payload
        except BaseException:
            self.bus.down()
            raise

    def close(self) -> None:
        from pipebolt.backend_factory import release

        with contextlib.suppress(Exception):
            release(self.backend)
        self.bus.down()

    def home(self, duration_s: float = 3.0) -> None:
        """Back to the home pose in joint space (the next row starts as the first did)."""
        b = self.backend
        q0 = b.read().q.copy()
        b.write(q0)
        n = round(duration_s / b.dt)
        for i in range(1, n + 1):
            s = 0.5 - 0.5 * math.cos(math.pi * i / n)
            b.read()
            b.write(q0 + s * (self.kin.q_home - q0))
            time.sleep(b.dt)  # roughly paced: the drives limit the speed anyway
            if i % 500 == 0:
                time.sleep(2e-4)

    def recover(self, probe_cycles: int = 20) -> str:
        """Bring the bus back to OP with the drives enabled before a row: between two rows
        no frame goes out (the bench builds the next rig, prints), and a gap longer than the
        slaves' SM watchdog (100 ms) leaves every slave in SAFE-OP+ERROR. The backend only
        sees that in its next cycles, so probe with holding cycles, then activate (AL error
        ack, back to OP, CiA 402 fault reset and enable) if they faulted."""
        from controller.errors import BackendError

        b = self.backend
        self.bus.fault("clear")
        with realtime():
            if b.state.value == "active":
                with contextlib.suppress(BackendError):
                    for _ in range(probe_cycles):
                        b.write(b.read().q)
                        time.sleep(b.dt)
            fault = b.fault if b.state.value == "fault" else ""
            if fault:
                b.activate()
        if b.state.value != "active":
            raise RuntimeError(f"the bus did not recover before the row: {b.state.value} {b.fault}")
        return fault

    def run(self, inject: Callable[[], None], window_s: float = 0.3) -> Figures:
        from pipebolt.rig import paced_step

        rig = build_rig(self.app, record=False, kin=self.kin, backend=self.backend)
        rig.cycle.set_payload(self.payload)
        cyc = rig.cycle
        recovered = self.recover()  # last before the loop: nothing between it and the first cycle
        n = np.asarray(self.app.controller.task.hole_normal_base, dtype=float)
        n /= np.linalg.norm(n)
        with realtime():
            cyc.start_assembly()
            t_search = t_inj = det = None
            # the backend's clock runs on across rows; a fresh cycle's t is 0 until its first
            # step (a limit from cyc.t here ended every row after the bus's first 60 s at once)
            t_end = self.backend.t + 60.0
            k = 0
            while cyc.t < t_end:
                m = paced_step(rig)
                k += 1
                if k % 500 == 0:
                    time.sleep(2e-4)  # never starve the kernel's RT throttling
                if t_search is None and cyc.sm.phase == Phase.SEARCH:
                    t_search = cyc.t
                if t_inj is None and t_search is not None and cyc.t >= t_search + 0.5:
                    inject()
                    t_inj = cyc.t
                    continue
                if t_inj is not None and det is None and (cyc.fault or cyc.sm.result):
                    det = (cyc.t, cyc.oMtool.translation.copy(), m.q.copy())
                    t_end = cyc.t + window_s
                    result, reason = cyc.sm.result.value, cyc.sm.reason or cyc.fault
                    moved = into = dq = 0.0
                    state = self.backend.state.value
                elif det is not None:
                    d = cyc.oMtool.translation - det[1]
                    moved = max(moved, float(np.linalg.norm(d)))
                    into = max(into, float(-d.dot(n)))
                    dq = max(dq, float(np.abs(m.q - det[2]).max()))
        self.bus.fault("clear")
        with realtime(), contextlib.suppress(Exception):
            if self.backend.state.value == "fault":
                self.backend.activate()
            self.home()
        if det is None:
            where = "never injected" if t_inj is None else f"injected at t = {t_inj:.3f} s"
            return Figures(
                False,
                result=cyc.sm.result.value,
                reason=cyc.fault,
                note=f"missed: {where}; at the end t = {cyc.t:.3f} s, phase "
                f"{cyc.sm.phase.value}, search from {t_search}",
            )
        action = "hold" if state == "active" else f"hold + drives {self.backend.cfg.fault_reaction}"
        return Figures(
            True,
            detection_ms=round((det[0] - t_inj) * 1e3, 3),
            action=action,
            result=result,
            reason=reason,
            motion_mm=moved * 1e3,
            into_plate_mm=into * 1e3,
            joint_rad=dq,
            record="headless rig (no record)",
            note="times in bus cycles of 1 ms"
            + (f"; re-activated before the row (after: {recovered[:60]})" if recovered else ""),
        )


def bus_cell(ctx) -> BusCell:
    if "bus_cell" not in ctx:
        ctx["bus_cell"] = BusCell(ctx["app"], ctx["kin"])
        ctx.setdefault("cleanup", []).append(ctx["bus_cell"].close)
    return ctx["bus_cell"]


def bus_row(name: str, kind: str, args: list, injected: str, detection: str, safe: str) -> None:
    def run(ctx) -> Figures:
        cell = bus_cell(ctx)
        if kind == "loop_stall":  # judged with the cell's tolerance, not the shared box's
            cell.backend.loop_stall_s = 0.02
            try:
                return cell.run(lambda: time.sleep(0.05))
            finally:
                cell.backend.loop_stall_s = cell.backend.cfg.loop_stall_s
        fig = cell.run(lambda: cell.bus.fault(kind, *args))
        if kind == "following_error" and fig.detected and "not following" not in fig.reason:
            # caught by something else, late (the task's jam check): not this row's detection
            fig.note = (
                f"missed by its detectors: ended {fig.result} after {fig.detection_ms:.0f} ms "
                f"({fig.reason})"
            )
            fig.detected = False
        return fig

    row(name, "vbus", injected=injected, detection=detection, safe_state=safe)(run)


_BUS_SAFE = "hold; the backend's fault reaction (quick stop) on the drives"
for _args in (
    ("bus: sensor stale", "sensor_stall", [], "the Axia80's sample counter and data freeze",
     "the backend's stale detector (sensor_stale_cycles = 10)", _BUS_SAFE),
    ("bus: sensor error status (NaN-equivalent)", "sensor_status", ["0x80000004"],
     "status 0x80000004 (any error, broken gage): the bus carries integers, never NaN",
     "the backend's status check (axia80.STATUS_ERRORS)", _BUS_SAFE),
    ("bus: sensor saturated", "sensor_status", ["0xC0000000"],
     "status bit 30 (sensing range exceeded) and bit 31",
     "the backend's status check (axia80.STATUS_ERRORS)", _BUS_SAFE),
    ("bus: drive fault", "drive_fault", [3, "0x2310"], "drive 3: fault bit, 0x603F = 0x2310",
     "the backend's CiA 402 state check", _BUS_SAFE),
    ("bus: slave leaves OP", "leave_op", [5], "slave 5 in SAFE-OP+ERROR (AL 0x001B)",
     "the working counter and the AL status", _BUS_SAFE),
    ("bus: lost frames", "drop_frames", [40], "the next 40 replies are not sent",
     "no frame for wkc_error_cycles (30 on this shared box, 3 on a cell)", _BUS_SAFE),
    ("bus: loop stall 50 ms", "loop_stall", [], "the master's loop thread sleeps 50 ms in the "
     "search (no frames; the drives keep the last target; the SM watchdog is 100 ms)",
     "the rig's wall-clock gap between cycles (a real-time backend) > loop_stall_s of the "
     "EtherCAT config (0.02 s, the cell's)",
     "hold (the drives stay enabled at the held command)"),
    ("bus: following error", "following_error", [6, 900000], "drive 6 (the wrist roll) lags "
     "its target by ~0.05 rad (the emulated arm moves there: on the shoulder that is 38 mm)",
     "SafetyMonitor.check_tool's angle term (max_tool_error_rad, 0.02 rad); the backend's "
     "0x60F4 bound (0.05 rad) cannot see it: the IK re-bases on the measured joints",
     "hold: a drive that does not follow cannot carry out a retract either"),
):  # fmt: skip
    bus_row(*_args)
