"""The fault matrix of issue 9 (docs/safety.md): every row of tests/fault_matrix.ROWS injected
and measured; the table printed and written to docs/safety.md.

    python bench/bench_faults.py [--quick] [--no-bus] [--rows NAME ...] [--with MODULE ...]
                                 [--out docs/safety.md]

Per row: detection time (injection -> the cycle that detects it), the action, the motion after
detection (largest tool displacement, of it towards the plate, largest joint motion) against
the same window of the run without the fault (the baseline measured in the same run), and
whether the run record is intact. --quick: the simulator and the fast process rows, no bus,
the unwritable store stopped early. The bus rows need root (tests/helpers.why_no_bus).
--with imports more row modules first (they register with fault_matrix.row).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import tempfile
import time
import traceback
from dataclasses import asdict
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))

import fault_matrix as fm  # noqa: E402
from helpers import why_no_bus  # noqa: E402
from safety_doc import render  # noqa: E402

from pipebolt.rig import load_kinematics  # noqa: E402
from pipebolt.settings import load_config  # noqa: E402

QUICK_SKIP = ("server killed (kill -9)",)  # a `pipebolt serve` start-up: slow on a loaded box


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--no-bus", action="store_true", help="skip the virtual-bus rows")
    p.add_argument("--rows", nargs="*", default=None, help="only these rows (names)")
    p.add_argument("--with", dest="modules", nargs="*", default=[], help="row modules to import")
    p.add_argument("--out", type=Path, default=REPO / "docs" / "safety.md")
    p.add_argument(
        "--results",
        type=Path,
        default=REPO / "bench" / "faults_results.json",
        help="the figures of every row run (with --rows: merged into the ones saved there)",
    )
    args = p.parse_args(argv)
    for mod in args.modules:
        importlib.import_module(mod)
    app = load_config()
    ctx = {"app": app, "kin": load_kinematics(app), "quick": args.quick}
    ctx["tmp"] = Path(tempfile.mkdtemp(prefix="pipebolt-faults-"))
    no_bus = why_no_bus() if not args.no_bus and not args.quick else "skipped"
    results = {}
    try:
        for name, r in fm.ROWS.items():
            if args.rows is not None and name not in args.rows:
                continue
            if (r.kind == "vbus" and no_bus) or (args.quick and name in QUICK_SKIP):
                continue
            t0 = time.perf_counter()
            try:
                fig = r.run(ctx)
            except Exception as exc:
                traceback.print_exc()
                fig = fm.Figures(False, note=f"row failed: {type(exc).__name__}: {exc}")
            fig.extra["wall_s"] = time.perf_counter() - t0
            results[name] = fig
            print(line(name, r, fig), flush=True)
    finally:
        for close in ctx.get("cleanup", []):
            close()
    command = "python bench/bench_faults.py" + (" --quick" if args.quick else "")
    if args.rows is not None and args.results.exists():  # re-measured rows replace their old
        saved = json.loads(args.results.read_text())
        results = {**{n: fm.Figures(**f) for n, f in saved.items() if n in fm.ROWS}, **results}
    args.results.write_text(json.dumps({n: asdict(f) for n, f in results.items()}, indent=1))
    args.out.write_text(render(fm.ROWS, results, command, no_bus))
    print(f"wrote {args.out} and {args.results}")
    missed = [n for n, f in results.items() if not f.detected and not fm.ROWS[n].pending]
    broken = [n for n, f in results.items() if f.record_intact is False]
    print(
        f"rows: {len(results)}; missed: {missed or 'none'}; records not intact: {broken or 'none'}"
    )
    return 1 if missed or broken else 0


def line(name: str, r: fm.Row, f: fm.Figures) -> str:
    if r.pending:
        return f"{name:42s} PENDING ({r.pending})"
    if not f.detected:
        return f"{name:42s} NOT DETECTED {f.result} {f.reason} {f.note}"
    base = f.extra.get("unfaulted_motion_mm")
    ratio = f" vs {base:.2f} mm unfaulted" if base else ""
    motion = "" if f.motion_mm is None else f" moved {f.motion_mm:.3f} mm{ratio}"
    return (
        f"{name:42s} {f.detection_ms:9.1f} ms  {f.action:24s} {f.result:15s}{motion}"
        f"  record {'ok' if f.record_intact else f.record_intact}"
    )


if __name__ == "__main__":
    sys.exit(main())
