"""MCAP recording (docs/mcap.md): the default demo's file, and what writing it costs the loop.

1. The file of the default headless demo (seed 0, ~50 s of robot time, calibration included):
   its size, the time to write it from the Recorder (the writer thread's path) and from the
   telemetry CSV (GET /runs/{id}/run.mcap, demo --mcap), and its message counts.
   [target: <= 10 MB]
2. The controller session's 1 kHz loop on the simulator, in real time, holding between runs
   (as the console's controller after a run): missed deadlines over windows of WINDOW_S,
   interleaved: no write; the demo's MCAP written as the writer thread does it at the end of
   every run (a child process, pipebolt/recording/worker.py); and the same write on a thread of the
   loop's process, which shares the GIL with the loop (why the child). The cost per run: the
   extra misses of one write over the cycles of a 50 s run. [target: <= 0.1 pp]
3. With --full N: N pairs of whole runs on a real-time session (calibration, assembly, and the
   writer's storing after it), `[recording] mcap` on and off, interleaved: the loop's missed
   deadlines from start() until 1 s after run_finished. Minutes per pair.

Run: python bench/bench_mcap.py [--windows 8] [--full N] [--no-priority]. Prints medians and
ratios; asserts nothing.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from backends.sim.warmup import compile_kernels
from pipebolt.demo import capture, summarize
from pipebolt.recording.record import run_metadata, write_run_mcap
from pipebolt.recording.recorded import Telemetry
from pipebolt.recording.worker import write_in_child
from pipebolt.rig import assemble, build_rig, calibrate
from pipebolt.session import Session
from pipebolt.settings import load_config

WINDOW_S = 4.0
RUN_S = 50.0  # a default demo run [s]


def demo_recording(app):
    """The default demo's telemetry (Recorder path) and summary."""
    rig = build_rig(app)
    calibrate(rig)
    assemble(rig)
    summary = summarize(capture(rig), 0.0, None)
    return Telemetry.from_recorder(rig.recorder, rig.cycle.sm.oMtask), summary


def file_figures(app, tel, summary, out: Path) -> None:
    meta = run_metadata(summary, run_id="bench", state="finished")
    times, stats = [], None
    for _ in range(3):
        stats = write_run_mcap(out / "run.mcap", tel, app, summary, meta)
        times.append(stats.write_s)
    csv = out / "telemetry.csv"
    rec_rows = tel.data
    with open(csv, "w") as fh:  # as Recorder.write_csv writes it
        fh.write(",".join(tel.columns) + "\n")
        for row, phase in zip(rec_rows.tolist(), tel.phases, strict=True):
            fh.write(",".join([f"{row[0]:.3f}", phase, *(f"{v:.6g}" for v in row[2:])]) + "\n")
    t0 = time.perf_counter()
    from_csv = Telemetry.from_csv(csv.read_bytes())
    parse_s = time.perf_counter() - t0
    csv_stats = write_run_mcap(out / "from-csv.mcap", from_csv, app, summary, meta)
    assert stats is not None
    span = tel.data[-1, 0] - tel.data[0, 0]
    print(f"1. default demo: {len(tel)} rows, {span:.1f} s of robot time")
    print(f"   MCAP size            {stats.size_bytes / 1e6:.2f} MB  (target <= 10 MB)")
    print(f"   write (Recorder)     median {statistics.median(times):.2f} s of 3")
    print(f"   write (CSV)          {parse_s:.2f} s parse + {csv_stats.write_s:.2f} s write, "
          f"{csv_stats.size_bytes / 1e6:.2f} MB")  # fmt: skip
    print("   messages             " + ", ".join(f"{k} {v}" for k, v in stats.messages.items()))


def overruns_in(s: Session, seconds: float, work=None) -> tuple[int, int]:
    """(missed deadlines, cycles) of the loop over `seconds`, with `work` on another thread."""
    c0, o0 = s.stats.cycles, s.stats.overruns
    th = None if work is None else threading.Thread(target=work, name="bench-writer")
    t_end = time.perf_counter() + seconds
    if th is not None:
        th.start()
    time.sleep(max(0.0, t_end - time.perf_counter()))
    if th is not None:
        th.join()
    return s.stats.overruns - o0, s.stats.cycles - c0


def window_figures(app, tel, summary, out: Path, windows: int, priority: bool) -> None:
    """A/B/C interleaved: nothing; the writer's path (a child process); the same write on a
    thread of the loop's process (what the child avoids)."""
    meta = run_metadata(summary, run_id="bench", state="finished")
    write_s: dict[str, list[float]] = {"child": [], "thread": []}

    def child() -> None:
        stats = write_in_child(out / "w.mcap", tel, app, summary, meta, out)
        write_s["child"].append(stats.write_s)

    def thread() -> None:
        write_s["thread"].append(write_run_mcap(out / "w.mcap", tel, app, summary, meta).write_s)

    cases = {"no write": None, "child process": child, "writer thread": thread}
    got: dict[str, list[tuple[int, int]]] = {k: [] for k in cases}
    with Session(app, out / "data", speed=1.0, priority=priority) as s:
        time.sleep(1.0)  # the loop settles
        for _ in range(windows):
            for name, work in cases.items():
                got[name].append(overruns_in(s, WINDOW_S, work))
        prio = s.priority
    print(f"2. loop holding at 1 kHz ({prio}), {windows} x {WINDOW_S:g} s windows per case, "
          f"interleaved; one MCAP write per window (child: median "
          f"{statistics.median(write_s['child']):.2f} s inside it, thread: "
          f"{statistics.median(write_s['thread']):.2f} s)")  # fmt: skip
    base = got["no write"]
    for name, runs in got.items():
        frac = statistics.median(o / c for o, c in runs)
        extra = statistics.median(o - ob for (o, _), (ob, _) in zip(runs, base, strict=True))
        per_run = 100 * extra / (RUN_S / app.controller.dt)
        print(f"   {name:<14} misses median {100 * frac:6.3f} % of the window "
              f"(per window: {', '.join(str(o) for o, _ in runs)}); "
              f"{extra:+.0f} per write = {per_run:+.4f} pp of a 50 s run")  # fmt: skip
    print("   target: <= 0.1 pp (the controller writes in a child process)")


def full_figures(app, out: Path, pairs: int, priority: bool) -> None:
    off = app.model_copy(update={"recording": app.recording.model_copy(update={"mcap": False})})
    results: dict[str, list[float]] = {"on": [], "off": []}
    for k in range(pairs):
        for name, cfg in (("on", app), ("off", off)):
            with Session(cfg, out / f"full-{name}-{k}", speed=1.0, priority=priority) as s:
                c0, o0 = s.stats.cycles, s.stats.overruns
                s.start(seed=0)
                while not any(e["kind"] == "run_finished" for e in s.events_since(0)[1]):
                    time.sleep(0.1)
                time.sleep(1.0)
                results[name].append((s.stats.overruns - o0) / (s.stats.cycles - c0))
    on, off_ = statistics.median(results["on"]), statistics.median(results["off"])
    print(f"3. whole runs, {pairs} pairs: misses with MCAP {100 * on:.3f} %, without "
          f"{100 * off_:.3f} %, difference {100 * (on - off_):+.3f} pp  (target <= 0.1 pp)")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=8, help="A/B window pairs of part 2")
    ap.add_argument("--full", type=int, default=0, help="pairs of whole real-time runs (part 3)")
    ap.add_argument("--no-priority", action="store_true", help="no SCHED_FIFO for the loop")
    args = ap.parse_args()
    compile_kernels()
    app = load_config()
    tel, summary = demo_recording(app)
    with tempfile.TemporaryDirectory(prefix="bench-mcap-") as d:
        out = Path(d)
        file_figures(app, tel, summary, out)
        window_figures(app, tel, summary, out, args.windows, not args.no_priority)
        if args.full:
            full_figures(app, out, args.full, not args.no_priority)


if __name__ == "__main__":
    main()
