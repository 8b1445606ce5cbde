"""The fault matrix's rows of the remote station (issue 9 parts 2 and 4): a corrupt credentials
file, and the operator link lost, both through `pipebolt serve` on the simulator.

Imported by fault_matrix (it registers these rows with its `row`); harness code, like
helpers.py.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
from fault_matrix import Figures, row, wait_until

LINK_TIMEOUT_S = 1.0  # the default link_timeout_s
TARGET_S = LINK_TIMEOUT_S + 0.1  # the bound
TOKEN = "fault-matrix-token-0123"
MOTION_WINDOW_S = 0.5


# ---- corrupt credentials file ------------------------------------------------------------------
def good_tokens(d: Path) -> dict:
    """A valid tokens.json with an operator and a viewer; returns its JSON."""
    from pipebolt.tokens_file import Role, TokensFile, make_entry

    with TokensFile.in_dir(d).editing() as entries:
        entries[:] = [
            make_entry("olga", Role.OPERATOR, "olga-token-0123456789abcdef"),
            make_entry("vic", Role.VIEWER, "vic-token-0123456789abcdef"),
        ]
    return json.loads((d / "tokens.json").read_text())


def credentials_cases(good: dict) -> dict[str, bytes]:
    """Corrupt tokens.json files: garbage, cut short, a bad role, a missing hash, wrong types."""
    text = json.dumps(good)

    def edited(**fields) -> bytes:
        entry = {**good["tokens"][0], **fields}
        entry = {k: v for k, v in entry.items() if v is not None}
        return json.dumps({**good, "tokens": [entry, *good["tokens"][1:]]}).encode()

    return {
        "garbage": b"\x00\xffnot json",
        "truncated": text[: len(text) // 2].encode(),
        "bad role": edited(role="superuser"),
        "missing hash": edited(hash=None),
        "wrong types": edited(n="16384"),
        "wrong shape": json.dumps({"version": 1, "tokens": {"olga": "operator"}}).encode(),
    }


def serve_refuses(d: Path) -> dict:
    """`pipebolt serve` on data dir `d`: exit code, time to exit, the error lines."""
    cmd = [sys.executable, "-m", "pipebolt.cli", "serve", "--data-dir", str(d)]
    cmd += ["--api-port", "0", "--viser-port", "0", "--token", TOKEN]
    from helpers import REPO

    t0 = time.monotonic()
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    ms = (time.monotonic() - t0) * 1e3
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    return {"code": r.returncode, "ms": ms, "lines": lines, "stdout": r.stdout}


def credentials_at_start(tmp: Path) -> dict[str, dict]:
    """Each corrupt tokens.json in its own data dir, `pipebolt serve` started on it."""
    base = tmp / "good"
    base.mkdir(parents=True, exist_ok=True)
    cases = credentials_cases(good_tokens(base))
    out = {}
    for name, data in cases.items():
        d = tmp / name.replace(" ", "_")
        d.mkdir(parents=True, exist_ok=True)
        (d / "tokens.json").write_bytes(data)
        got = serve_refuses(d)
        path = str(d / "tokens.json")
        got["clear"] = (
            got["code"] == 2
            and len(got["lines"]) == 1
            and path in got["lines"][0]
            and "allowed" in got["lines"][0]
            and "controller ready" not in got["stdout"]
            and not (d / "runs.sqlite").exists()  # nothing was started
        )
        out[name] = got
    return out


def credentials_while_running(tmp: Path) -> dict:
    """The file turns corrupt under a running server: the last good set stays in force and
    /status shows `credentials_problem` (detection: the write -> the next request sees it)."""
    from helpers import Served, api_json

    d = tmp / "running"
    d.mkdir(parents=True, exist_ok=True)
    good_tokens(d)
    srv = Served(d, TOKEN, timeout=240.0)
    try:
        olga = "olga-token-0123456789abcdef"
        before = api_json("GET", srv.api + "/status", olga)[0]
        t0 = time.monotonic()
        (d / "tokens.json").write_text('{"version": 1, "tokens": [{"name": "olga"')
        status, body = api_json("GET", srv.api + "/status", olga)
        ms = (time.monotonic() - t0) * 1e3
        problem = body.get("credentials_problem") if isinstance(body, dict) else None
        viewer = api_json("GET", srv.api + "/status", "vic-token-0123456789abcdef")[0]
        wrong = api_json("GET", srv.api + "/status", "no-such-token-0123456789")[0]
    finally:
        srv.close()
    return {
        "before": before,
        "status": status,
        "viewer": viewer,
        "wrong": wrong,
        "problem": problem,
        "ms": ms,
        "kept": before == status == viewer == 200 and wrong == 401 and bool(problem),
    }


def corrupt_credentials(tmp: Path, running: bool = True) -> Figures:
    cases = credentials_at_start(tmp)
    live = credentials_while_running(tmp) if running else None
    refused = all(c["clear"] for c in cases.values())
    ok = refused and (live is None or live["kept"])
    first = next(iter(cases.values()))["lines"]
    record = "no run: nothing started (no runs.sqlite)"
    if live is not None:
        record += (
            f"; corrupted while running: the last good set kept (status {live['status']}, "
            f"a wrong token {live['wrong']}), credentials_problem after "
            f"{live['ms']:.0f} ms: {(live['problem'] or '')[:80]}"
        )
    return Figures(
        ok,
        detection_ms=float(np.median([c["ms"] for c in cases.values()])),
        action="refuse to start (exit 2), one line naming the file, what is wrong and allowed",
        result="exit 2",
        reason="; ".join(f"{n}: exit {c['code']}" for n, c in cases.items()),
        record=record,
        record_intact=ok,
        note="detection = process start to exit (median of the cases, imports included); "
        f"e.g. `{first[0] if first else ''}`",
        extra={
            "cases": {
                n: {k: c[k] for k in ("code", "ms", "lines", "clear")} for n, c in cases.items()
            },
            "running": live,
        },
    )


@row(
    "corrupt credentials file",
    "process",
    injected="tokens.json garbage, cut short, with a bad role, a missing hash, a wrong type, "
    "the wrong shape; and one turning corrupt while the server runs",
    detection="at start: TokensFile.load in `pipebolt serve` before the controller starts; "
    "running: the reload on the next request (the file's inode, mtime and size)",
    safe_state="refuse to start (exit 2) with one line naming the file, what is wrong and what "
    "is allowed: nothing started, nothing moves. Running: the last good set stays in force, "
    "GET /status `credentials_problem` and the log say so (no lock-out of the operators)",
)
def _credentials(ctx) -> Figures:
    return corrupt_credentials(ctx["tmp"] / "credentials")


# ---- operator link lost -----------------------------------------------------------------------
RENEWER = textwrap.dedent(
    """
    import sys, time, urllib.request
    url, token = sys.argv[1], sys.argv[2]
    first = True
    while True:  # what an operator's dashboard does: renew every 50 ms
        req = urllib.request.Request(url + "/heartbeat", method="POST", data=b"")
        req.add_header("Authorization", "Bearer " + token)
        try:
            urllib.request.urlopen(req, timeout=2).read()
            if first:
                print("renewing", flush=True)
                first = False
        except OSError:
            pass
        time.sleep(0.05)
    """
)


def renewer(api: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", RENEWER, api, TOKEN], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "renewing"
    return proc


def _stop(proc: subprocess.Popen) -> None:
    proc.kill()
    proc.wait()


def served_with(d: Path, action: str):
    from helpers import REPO, SERVE, Served

    config = d / "pipebolt.toml"
    config.write_text(
        (REPO / "config" / "pipebolt.toml").read_text()
        + f"\n[controller.operator_link]\nlink_timeout_s = {LINK_TIMEOUT_S}\n"
        f'on_link_loss = "{action}"\n'
    )
    # --open-reads: the harness polls /status without a token, which renews nothing
    template = SERVE + f" --config {config} --open-reads"
    return Served(d, TOKEN, template=template, heartbeat=False, timeout=240)


def motion_after(rows: list[dict], t0: float, normal: np.ndarray, window_s: float) -> tuple:
    """Largest tool displacement [mm] and of it towards the plate over [t0, t0 + window_s]
    in the run's telemetry rows (robot time)."""
    ts = np.array([float(r["t"]) for r in rows])
    xyz = np.array([[float(r["x"]), float(r["y"]), float(r["z"])] for r in rows])
    sel = (ts >= t0 - 1e-6) & (ts <= t0 + window_s)  # from the sample at the trip on
    if sel.sum() < 2:
        return None, None, 0
    p = xyz[sel]
    d = p - p[0]
    return (
        float(np.linalg.norm(d, axis=1).max() * 1e3),
        float((-d @ normal).max() * 1e3),
        int(sel.sum()),
    )


def link_lost(app, tmp: Path, action: str = "hold", phase: str = "search") -> Figures:
    """`pipebolt serve` (simulator) with a run moving the arm, its only renewer (a process
    sending POST /heartbeat every 50 ms) killed with SIGKILL once the run is in `phase`
    ("calibrate" or an assembly phase). Hold: wait, a new renewer (the link is back), resume,
    then the run to its end (phase "calibrate": stop). Retract: the run ends link_lost."""
    import httpx
    from helpers import api_json

    from pipebolt.runstore import RunStore

    d = tmp / f"link_{action}_{phase}"
    d.mkdir(parents=True, exist_ok=True)
    srv = served_with(d, action)
    direct = httpx.Client(base_url=srv.api, timeout=10.0)  # no token: renews nothing
    status = lambda: direct.get("/status").json()  # noqa: E731
    ren = renewer(srv.api)
    try:
        code, body = api_json("POST", srv.api + "/start", TOKEN, {})
        assert code == 200, body
        run_id = body["data"]["run_id"]
        # polled slowly: a harness hammering the server is not the station it stands for
        before = wait_until(lambda: (s := status())["phase"] == phase and s, 180.0, 0.05)
        assert before, f"the run never reached {phase}: {status()}"
        _stop(ren)
        killed = time.monotonic()
        st = wait_until(lambda: (s := status())["lease"]["last_loss"] and s, 5.0, 0.01)
        loss = st["lease"]["last_loss"] if st else None
        if loss is None:
            return Figures(False, note=f"no trip within 5 s: {status()}")
        if loss["last_renewal_monotonic"] < killed - 0.5:  # tripped before the kill
            return Figures(False, note=f"a false trip while renewing: {loss}")
        state = st["state"]
        time.sleep(MOTION_WINDOW_S + 0.2)
        held = status()
        ren = renewer(srv.api)  # the link is back
        end_by = "finished"
        if action == "hold":
            if phase == "calibrate":
                code, _ = api_json("POST", srv.api + "/stop", TOKEN, {})
                end_by = "stopped"
            else:
                code, _ = api_json("POST", srv.api + "/resume", TOKEN, {})
            assert code == 200
        final = wait_until(
            lambda: (s := status())["state"] in ("idle", "stopped", "fault") and s, 240.0, 0.1
        )
        _stop(ren)
        wait_until(  # filed
            lambda: (r := direct.get(f"/runs/{run_id}").json())["state"] != "running" and r,
            20.0,
        )
    finally:
        if ren.poll() is None:
            _stop(ren)
        direct.close()
        srv.close()
    with RunStore(d / "runs.sqlite") as store:
        rec = store.get_run(run_id)
        csv_bytes = store.telemetry_csv(run_id) or b""
    import csv
    import io

    rows = list(csv.DictReader(io.StringIO(csv_bytes.decode())))
    n = np.asarray(app.controller.task.hole_normal_base, dtype=float)
    n /= np.linalg.norm(n)
    moved, into, samples = motion_after(rows, loss["t"], n, MOTION_WINDOW_S)
    age_s = loss["detected_monotonic"] - loss["last_renewal_monotonic"]
    kinds = [e["kind"] for e in rec["summary"].get("link_events", [])]
    want = {"hold": ["link_lost", "resumed"], "retract": ["link_lost"]}[action]
    if end_by == "stopped":
        want = ["link_lost"]
    last_t = float(rows[-1]["t"]) if rows else math.nan
    done = [p["t_start"] for p in rec["summary"].get("phases", []) if p["name"] == "done"]
    expect_state = {"hold": end_by, "retract": "finished"}[action]
    expect_result = {"hold": "ok" if end_by == "finished" else "stopped", "retract": "link_lost"}
    intact = (
        rec["state"] == expect_state
        and rec["result"] == expect_result[action]
        and kinds[: len(want)] == want
        and len(rows) > 0
        and (not done or last_t >= done[0] - 0.011)
    )
    action_seen = {"paused": "hold (paused)"}.get(state, state)
    if action == "retract":
        action_seen = "abort-retract"
    detected = loss["action"] == action
    return Figures(
        detected,
        detection_ms=age_s * 1e3,
        action=action_seen,
        result=rec["result"],
        reason=f"link_lost after {loss['age_s']:.3f} s without a renewal "
        f"(link_timeout_s = {loss['timeout_s']:g} s) in {loss['phase']}",
        motion_mm=moved,
        into_plate_mm=into,
        record=f"{rec['state']}, result {rec['result']}, link events {kinds}, {len(rows)} CSV "
        f"rows to t = {last_t:.2f} s",
        record_intact=intact,
        note=f"detection = the last renewal -> the trip (target <= {TARGET_S * 1e3:.0f} ms); "
        f"the renewer killed {(loss['detected_monotonic'] - killed) * 1e3:.0f} ms before the trip",
        extra={
            "loss": loss,
            "within_target": age_s <= TARGET_S,
            "kill_to_trip_ms": (loss["detected_monotonic"] - killed) * 1e3,
            "phase_before": before["phase"],
            "state_after": held["state"],
            "phase_after": held["phase"],
            "final": {k: final.get(k) for k in ("state", "result", "reason")} if final else None,
            "link_events": kinds,
            "samples_after": samples,
        },
    )


@row(
    "operator link lost",
    "process",
    injected="`pipebolt serve` (sim), a run in the search; its only renewer (a process sending "
    "POST /heartbeat every 50 ms, as the dashboard) killed with SIGKILL",
    detection="the controller's lease watchdog: no renewal for link_timeout_s (1 s)",
    safe_state="on_link_loss = hold (default): paused in the compliant hold, nothing turns; the "
    "link back, POST /resume goes on where it stopped; the run's record has the link events",
)
def _link_lost(ctx) -> Figures:
    return link_lost(ctx["app"], ctx["tmp"], "hold")


@row(
    "operator link lost (retract)",
    "process",
    injected="as 'operator link lost', on_link_loss = retract",
    detection="the controller's lease watchdog: no renewal for link_timeout_s (1 s)",
    safe_state="abort-retract: out of the thread if in, away from the plate; the run filed with "
    "the result link_lost",
)
def _link_lost_retract(ctx) -> Figures:
    return link_lost(ctx["app"], ctx["tmp"], "retract")
