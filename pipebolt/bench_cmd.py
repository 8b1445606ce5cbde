"""`pipebolt bench`: run the committed benchmarks; each prints medians and baseline ratios."""

from __future__ import annotations

import runpy
import sys

from . import REPO_ROOT

BENCHES = {
    "cycle": "bench_cycle.py",
    "targets": "bench_targets.py",
    "stiffness": "bench_stiffness.py",
    "admittance": "bench_admittance.py",
    "calibration": "bench_calibration.py",
    "stop": "bench_stop_latency.py",
    "view": "bench_view.py",
}


def register(sub) -> None:
    p = sub.add_parser("bench", help="run benchmarks (medians and ratios against a baseline)")
    p.add_argument(
        "names",
        nargs="*",
        choices=[*BENCHES, []],
        metavar="NAME",
        help=f"which benchmarks (default: all of {', '.join(BENCHES)})",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    names = args.names or list(BENCHES)
    for name in names:
        path = REPO_ROOT / "bench" / BENCHES[name]
        if not path.exists():
            print(f"== {name}: {path.name} not present, skipped")
            continue
        print(f"== {name} ({path.name})", flush=True)
        saved = sys.argv
        sys.argv = [str(path)]
        try:
            runpy.run_path(str(path), run_name="__main__")
        finally:
            sys.argv = saved
    return 0
