"""Issue 11's fastening campaign: the whole calibrate + assemble cycle in fasten mode with a
random thread start, backspin to the click and the bolt run down 5 turns by re-gripping, over
contact stiffness log-uniform in 2e4..1e6 N/m, and the check of the issue's targets.

Each trial draws from its own seed (pipebolt/campaign.py): hole offset uniform in a 5 mm disc,
tilt in [0, 1] deg, tool mass error +-10 %, sensor noise, cross-threading injected in 10 % of the
trials, the contact stiffness (plate and thread axial, from its own stream); the thread-start
phase is uniform over a turn from the trial's simulator seed. The same campaign from the
command line:

    pipebolt campaign --trials 200 --seed 0 --offset-radius-mm 5 --max-tilt-deg 1 \\
        --mass-error 0.1 --cross-thread-fraction 0.1 --contact-stiffness-range 2e4,1e6 \\
        --screw-mode fasten --target-turns 5 --thread-start random

Targets (issue 11), printed as met / MISSED:
- at least 99 % of the clean trials ok, each with the target turns engaged;
- every injected cross-thread detected (result cross_thread, never success);
- peak contact force at most 15 N (every trial);
- search Fz RMS at most 0.5 N (every trial that has one).

Run: python bench/bench_fasten.py [--trials 200] [--seed 0] [--workers 2] [--json out.json]
     [--csv rows.csv] [--contact-stiffness-range 2e4,1e6]
Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pipebolt.campaign import CampaignSpec, run_campaign, write_rows_csv
from pipebolt.cell_options import parse_stiffness_range
from pipebolt.settings import DEFAULT_CONFIG, load_config, with_updates

PEAK_FORCE_N = 15.0
FZ_RMS_N = 0.5
SUCCESS = 0.99


def target_check(rows: list[dict], target_turns: float) -> list[tuple[str, bool, str]]:
    """(target, met, the figure) for each of issue 11's campaign targets."""
    clean = [r for r in rows if not r["injected_cross_thread"]]
    injected = [r for r in rows if r["injected_cross_thread"]]
    done = [r for r in clean if r["success"] and r.get("engaged_turns", 0.0) >= target_turns - 1e-3]
    rate = len(done) / len(clean) if clean else float("nan")
    detected = sum(r["result"] == "cross_thread" and not r["success"] for r in injected)
    peak = max(r["peak_force_N"] for r in rows)
    rms = [r["search_fz_rms_error_N"] for r in rows if r["search_fz_rms_error_N"] is not None]
    rms_max = max(rms) if rms else float("nan")
    return [
        (
            f">= {SUCCESS:.0%} ok with {target_turns:g} turns engaged",
            rate >= SUCCESS,
            f"{len(done)}/{len(clean)} = {rate:.3f}",
        ),
        (
            "every injected cross-thread detected",
            detected == len(injected),
            f"{detected}/{len(injected)}",
        ),
        (
            f"peak contact force <= {PEAK_FORCE_N:g} N",
            peak <= PEAK_FORCE_N,
            f"max {peak:.2f} N, median {np.median([r['peak_force_N'] for r in rows]):.2f} N",
        ),
        (
            f"search Fz RMS <= {FZ_RMS_N:g} N",
            rms_max <= FZ_RMS_N,
            f"max {rms_max:.3f} N, median {np.median(rms):.3f} N ({len(rms)} trials)",
        ),
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--target-turns", type=float, default=5.0)
    ap.add_argument("--cross-thread-fraction", type=float, default=0.10)
    ap.add_argument(
        "--contact-stiffness-range",
        type=parse_stiffness_range,
        default=(2e4, 1e6),
        metavar="LO,HI",
        help="log-uniform per trial [N/m] (default 2e4,1e6)",
    )
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--csv", type=Path, default=None, help="one line per trial")
    args = ap.parse_args()
    app = load_config(DEFAULT_CONFIG)
    screw = {"screw": {"mode": "fasten", "target_turns": args.target_turns}}
    app = app.model_copy(update={"controller": with_updates(app.controller, screw)})
    thread = {"thread": {"start_phase": "random"}}
    app = app.model_copy(update={"sim": with_updates(app.sim, thread)})
    spec = CampaignSpec(
        trials=args.trials,
        seed=args.seed,
        offset_radius_m=0.005,
        max_tilt_deg=1.0,
        mass_error=0.10,
        cross_thread_fraction=args.cross_thread_fraction,
        contact_stiffness_range=args.contact_stiffness_range,
    )

    def on_trial(done: int, total: int, row: dict) -> None:
        rms = row["search_fz_rms_error_N"]
        print(
            f"  {done:3d}/{total}  {row['result']:<15} k {row['contact_stiffness_N_m']:8.3g}  "
            f"turns {row.get('engaged_turns', 0):4.2f}  regrips {row.get('regrips', 0):g}  "
            f"backspin {row.get('thread_start_backspin_deg') or float('nan'):6.1f} deg  "
            f"peak {row['peak_force_N']:5.2f} N  fz rms "
            f"{float('nan') if rms is None else rms:5.3f} N  x-thread "
            f"{row['injected_cross_thread']}",
            flush=True,
        )

    r = run_campaign(app, spec, args.workers, on_trial)
    rows = r.pop("rows")
    f = r.get("fasten") or {}
    lo, hi = args.contact_stiffness_range
    print(
        f"\nfasten campaign: {r['trials']} trials, seed {args.seed}, target "
        f"{args.target_turns:g} turns, contact stiffness log-uniform {lo:g}..{hi:g} N/m"
    )
    print(f"  results                     {r['results']}")
    print(f"  success (clean trials)      {r['success_rate']:.3f}")
    print(
        f"  cross-thread detected       {r['cross_thread_detected']} of "
        f"{r['injected_cross_thread']} (reported success: {r['cross_thread_reported_success']})"
    )
    print(f"  engaged turns (ok trials)   {f.get('engaged_turns_ok')}")
    print(f"  regrips                     {f.get('regrips')}")
    print(f"  backspin to the click [deg] {f.get('thread_start_backspin_deg')}")
    print(f"  search time median [s]      {r['search_time_s']['median']}")
    print(f"  wall time [s]               {r['wall_time_s']:.0f}")
    if r["failures"]:
        print("  failures:", json.dumps(r["failures"], indent=2))
    print("\ntargets (issue 11):")
    for name, met, figure in target_check(rows, args.target_turns):
        print(f"  {'met   ' if met else 'MISSED'}  {name:<40} {figure}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(r, indent=2) + "\n")
    if args.csv is not None:
        write_rows_csv(args.csv, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
