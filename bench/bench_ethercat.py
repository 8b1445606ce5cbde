"""The EtherCAT backend over the virtual bus at 1 kHz.

Default mode: the backend from the factory (pipebolt.backend_factory.make_backend) driven by
the rig the headless demo builds (pipebolt.rig.build_rig), paced as the controller's loop thread
paces itself (SCHED_FIFO 50, absolute deadlines: pipebolt/pacing.py). Phases, all in one run:
1. baseline: the same paced loop without the bus (just the pacing) for a few seconds;
2. bring-up: open -> OP, and activate (CiA 402 enable of the 6 drives);
3. run: `--seconds` of calibration + assembly (then holding), each cycle receive -> control ->
   send as pipebolt.rig.step does;
4. round trip: send -> receive of one frame, holding still;
5. faults: each fault kind injected through the emulator's control socket while joint 1 moves,
   cycles from the fault showing in the inputs to the quick stop/hold in the outputs (the
   emulator's own bookkeeping), then `clear` and the recovery time of activate();
6. seeds: `pipebolt demo --headless` on `--seeds` (default 0-4), on the simulator and over a
   fresh bus of the same seed, summary figures side by side (tests/helpers.sim_and_bus_demo).

`--console`: the issue's target run instead (bench_console_ethercat.py).

Run (root): python bench/bench_ethercat.py [--seconds 60] [--seeds 0,1,2,3,4] [--name NAME]
            python bench/bench_ethercat.py --seeds-only [--seeds 0,1,2,3,4]
            python bench/bench_ethercat.py --console [--seconds 60]
Prints medians and ratios; asserts nothing.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # helpers.py
sys.path.insert(0, str(ROOT / "bench"))  # ethercat_console.py (also when run by pipebolt bench)

from ethercat_console import run_console  # noqa: E402
from helpers import DEMO_TOLERANCE, demo_differences, sim_and_bus_demo  # noqa: E402

from pipebolt.backend_factory import make_backend  # noqa: E402
from pipebolt.pacing import raise_priority, sleep_until  # noqa: E402
from pipebolt.rig import build_rig, load_kinematics  # noqa: E402
from pipebolt.settings import load_config  # noqa: E402

FAULTS = [
    ("drive_fault", [3, "0x2310"]),
    ("sensor_status", ["0x80000004"]),
    ("sensor_stall", []),
    ("following_error", [2, 900000]),
    ("wkc_short", [4, 10]),
    ("leave_op", [5]),
    ("drop_frames", [5]),
]


def pct(v, q: float) -> float:
    return float(np.percentile(np.asarray(v), q)) if len(v) else math.nan


def paced(period: float, seconds: float, body) -> dict:
    """Run body() on absolute deadlines; lateness of each wake-up and deadline misses
    (a cycle that ends after its deadline, counted as the controller counts overruns)."""
    n = round(seconds / period)
    late, busy = np.zeros(n), np.zeros(n)
    misses = 0
    release = time.perf_counter() + period
    for i in range(n):
        sleep_until(release)
        t0 = time.perf_counter()
        late[i] = t0 - release
        body()
        end = time.perf_counter()
        busy[i] = end - t0
        deadline = release + period
        misses += end > deadline
        release = deadline if end < deadline + period else end
    return {"n": n, "late": late, "busy": busy, "misses": misses}


def vbus(*args: str) -> str:
    cmd = [sys.executable, "-m", "pipebolt.cli", "vbus", *args]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    if r.returncode:
        raise SystemExit(f"pipebolt vbus {' '.join(args)} failed:\n{r.stdout}{r.stderr}")
    return r.stdout


def pin_away_from(pid: int) -> str:
    """Keep the loop thread off the emulator's CPUs: two SCHED_FIFO threads on one CPU hit the
    kernel's real-time throttling (950 ms per s) and stall for 50 ms."""
    try:
        theirs = os.sched_getaffinity(pid)
        free = os.sched_getaffinity(0) - theirs
        if free:
            os.sched_setaffinity(0, free)
            return f"pinned to CPU {sorted(free)} (emulator on {sorted(theirs)})"
    except OSError:
        pass
    return "not pinned"


class Runner:
    """The controller's cycle order (pipebolt.rig.step): receive the frame sent last cycle,
    control, send; calibration first, then the assembly, then holding."""

    def __init__(self, rig):
        self.rig = rig
        self.b = rig.backend
        self.mode = "calibrate"
        self.faults: list[tuple[int, str]] = []  # (cycle, cause) of each trip during the run

    def step(self) -> None:
        b, cyc = self.b, self.rig.cycle
        m = b.read()
        if not m.ok and (not self.faults or self.faults[-1][1] != m.fault):
            self.faults.append((b.cycles, m.fault))
        b.write(cyc.update(m))
        if self.mode == "calibrate" and cyc.mode.value != "calibrate":
            cyc.start_assembly()
            self.mode = "assemble"
        elif self.mode == "assemble" and cyc.sm.finished:
            self.mode = "hold"


def round_trips(b, period: float, seconds: float) -> np.ndarray:
    """Send -> receive of one frame (incl. packing and decoding), holding still, paced."""
    q = b.q.copy()
    rtt = []

    def body():
        t0 = time.perf_counter()
        b.write(q)
        b.read()
        rtt.append(time.perf_counter() - t0)

    b.read()  # the frame in flight
    paced(period, seconds, body)
    b.write(q)
    return np.asarray(rtt)


def fault_phase(b, control: Path, period: float) -> list[dict]:
    from backends.vbus.control import request

    out = []
    for kind, args in FAULTS:
        q0 = b.read().q.copy()
        b.write(q0)
        k = [0]

        def moving(q0=q0, k=k):
            q = q0.copy()
            q[0] += 0.01 * math.sin(2 * math.pi * k[0] * period)  # 1 Hz, 10 mrad: targets move
            k[0] += 1
            m = b.read()
            b.write(q)
            return m

        paced(period, 0.2, moving)
        event = request(control, kind, *args)["event"]
        detected = None
        for i in range(1000):
            m = moving()
            if not m.ok:
                detected = i + 1
                break
            time.sleep(0.0005)
        for _ in range(5):
            b.read()
            b.write(q0)
        ev = next(e for e in request(control, "stats")["events"] if e["id"] == event)
        request(control, "clear")
        t0 = time.perf_counter()
        b.activate()
        recovery = time.perf_counter() - t0
        out.append(
            {
                "kind": kind,
                "cause": m.fault,
                "detected_after": detected,
                "reaction": ev["reaction"],
                "cycles": ev["cycles_to_reaction"],
                "recovery_s": recovery,
            }
        )
    return out


FIGURES = ("result", "search_time_s", "peak_force_N", "peak_torque_Nm", "turns", "wall_time_s")


def seeds_phase(seeds: list[int], name: str) -> list[tuple[int, dict, dict]]:
    """`pipebolt demo --headless` per seed on the simulator and over a fresh bus of that seed."""
    import tempfile

    out = []
    with tempfile.TemporaryDirectory(prefix="bench-ethercat-") as tmp:
        for seed in seeds:
            sim, bus = sim_and_bus_demo(seed, Path(tmp) / f"seed{seed}", name)
            out.append((seed, {k: sim.get(k) for k in FIGURES}, {k: bus.get(k) for k in FIGURES}))
            print(f"  seed {seed}: sim {out[-1][1]}\n          bus {out[-1][2]}", flush=True)
    return out


def print_seeds(per_seed: list[tuple[int, dict, dict]]) -> None:
    print("== seeds: pipebolt demo --headless, simulator | EtherCAT over the bus (1 kHz paced)")
    keys = ("search_time_s", "peak_force_N", "turns")
    for seed, a, b in per_seed:
        pair = "  ".join(f"{k} {_f(a[k])} | {_f(b[k])}" for k in keys)
        print(
            f"  seed {seed}: {a['result']} | {b['result']}  {pair}  (wall {_f(a['wall_time_s'])}"
            f" | {_f(b['wall_time_s'])} s)"
        )
    diffs = [demo_differences(a, b) for _, a, b in per_seed]
    for k in keys:
        d = [x[k] for x in diffs if math.isfinite(x[k])]
        if d:
            print(
                f"  |bus - sim| {k}: median {statistics.median(d):.4g}, max {max(d):.4g} "
                f"(tolerance {DEMO_TOLERANCE[k]:g})"
            )
    same = sum(a["result"] == b["result"] for _, a, b in per_seed)
    print(f"  same result on {same} / {len(per_seed)} seeds")


def _f(v) -> str:
    return "-" if v is None else f"{v:.4f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the 1 kHz run [s]")
    ap.add_argument("--name", default=f"e2eb{os.getpid() % 10000}", help="vbus name")
    ap.add_argument("--seeds", default="0,1,2,3,4", help="seeds of phase 6 ('' skips it)")
    ap.add_argument("--seeds-only", action="store_true", help="only phase 6")
    ap.add_argument(
        "--console", action="store_true", help="the target run with the console attached instead"
    )
    ap.add_argument(
        "--baseline-seconds",
        type=float,
        default=20.0,
        help="--console: the same clients on a simulator serve first, for the ratios [s]",
    )
    args = ap.parse_args()
    if os.geteuid() != 0:
        raise SystemExit(
            "bench_ethercat needs root (veth pair, raw sockets, SCHED_FIFO): run it as root"
        )
    seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    if args.console:
        run_console(args.seconds, args.baseline_seconds)
        return
    if args.seeds_only:
        print_seeds(seeds_phase(seeds, args.name))
        return

    app = load_config()
    kin = load_kinematics(app)
    period = app.controller.dt
    priority = raise_priority(True)

    base = paced(period, min(10.0, args.seconds), lambda: None)

    ifname = vbus("up", "--name", args.name).strip().splitlines()[-1].split(": ", 1)[1]
    state = Path("/run/pipebolt-vbus", args.name)
    control = state / "control.sock"
    pinned = pin_away_from(int((state / "pid").read_text()))
    b = None
    try:
        b = make_backend(app, "ethercat", kin=kin, ifname=ifname)  # configured and enabled
        t_op = b.timings["open_to_op_s"]
        t_enabled = t_op + b.timings["enable_s"]
        rig = build_rig(app, record=False, kin=kin, backend=b)
        runner = Runner(rig)
        rig.cycle.start_calibration()
        gc.collect()
        gc.freeze()
        run = paced(period, args.seconds, runner.step)
        bus_errors = (b.wkc_errors, b.frames_lost, list(b.bad_frames)[:12])
        rtt = round_trips(b, period, min(10.0, args.seconds)) * 1e6
        sm = rig.cycle.sm
        result = sm.result.value if runner.mode != "calibrate" else "(still calibrating)"
        faults = fault_phase(b, control, period)
    finally:
        if b is not None:
            b.close()
        vbus("down", "--name", args.name)
    per_seed = seeds_phase(seeds, args.name) if seeds else []
    print(f"loop thread: {priority}, {pinned}, period {period * 1e3:g} ms")
    us = 1e6
    print("\n== baseline: the paced loop alone (no bus)")
    print(
        f"  wake-up late p50 {pct(base['late'], 50) * us:.0f} us, p99 "
        f"{pct(base['late'], 99) * us:.0f} us; deadline misses {base['misses']} / {base['n']} "
        f"= {100 * base['misses'] / base['n']:.2f} %"
    )
    print("== bring-up")
    print(
        f"  open -> OP {t_op * 1e3:.0f} ms, open -> all drives enabled {t_enabled * 1e3:.0f} ms "
        f"(target < 5000 ms)"
    )
    print(f"== run: {args.seconds:g} s at 1 kHz over the bus, controller calibrating + assembling")
    print(
        f"  assembly: {result}, turns {sm.metrics.get('turns', 0.0):.3f}, phase at the end "
        f"{runner.mode}"
    )
    for cycle, cause in runner.faults:
        print(f"  FAULT at bus cycle {cycle}: {cause}")
    print(
        f"  WKC errors {bus_errors[0]}, frames lost {bus_errors[1]} in {run['n']} cycles (target 0)"
    )
    if bus_errors[2]:
        print(f"  bad frames (bus cycle, wkc), first 12: {bus_errors[2]}")
    print(
        f"  deadline misses {run['misses']} / {run['n']} = {100 * run['misses'] / run['n']:.2f} % "
        f"(target <= 0.5 %), baseline {100 * base['misses'] / base['n']:.2f} %"
    )
    print(
        f"  frame round trip send -> receive (incl. pack/decode, {len(rtt)} frames after the "
        f"run): p50 {pct(rtt, 50):.0f} us, p99 {pct(rtt, 99):.0f} us, max {rtt.max():.0f} us"
    )
    busy_r = pct(run["busy"], 50) * us
    print(
        f"  cycle work p50 {busy_r:.0f} us, p99 {pct(run['busy'], 99) * us:.0f} us; wake-up late "
        f"p50 {pct(run['late'], 50) * us:.0f} us, p99 {pct(run['late'], 99) * us:.0f} us "
        f"(x{pct(run['late'], 99) / max(pct(base['late'], 99), 1e-9):.1f} the baseline p99)"
    )
    print("== faults: cycles from showing in the inputs to the reaction in the outputs (emulator)")
    for f in faults:
        print(
            f"  {f['kind']:16s} {f['reaction'] or '-':10s} {f['cycles']} cycles "
            f"(tripped {f['detected_after']} cycles after the inject command); recovery "
            f"{f['recovery_s'] * 1e3:.0f} ms; cause: {f['cause']}"
        )
    cycles = [f["cycles"] for f in faults if f["cycles"] is not None]
    if cycles:
        print(f"  median {statistics.median(cycles):g} cycles, max {max(cycles)} (target <= 2)")

    if per_seed:
        print_seeds(per_seed)


if __name__ == "__main__":
    main()
