"""`pipebolt bench`: run the committed benchmarks; each prints medians and baseline ratios."""

from __future__ import annotations

import os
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
    "ethercat": "bench_ethercat.py --console",  # issue 8's target: the console over the vbus
}
NEEDS_ROOT = {"ethercat": "a veth pair, raw sockets and SCHED_FIFO"}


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
        script, *bench_args = BENCHES[name].split()
        path = REPO_ROOT / "bench" / script
        if not path.exists():
            print(f"== {name}: {path.name} not present, skipped")
            continue
        if name in NEEDS_ROOT and os.geteuid() != 0:
            print(f"== {name}: skipped, needs root ({NEEDS_ROOT[name]}); run it as root")
            continue
        print(f"== {name} ({' '.join([path.name, *bench_args])})", flush=True)
        saved = sys.argv
        sys.argv = [str(path), *bench_args]
        try:
            runpy.run_path(str(path), run_name="__main__")
        finally:
            sys.argv = saved
    return 0
