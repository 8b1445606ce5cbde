"""Fasten mode (issue 11) as a campaign: the whole calibrate + assemble cycle with a random
thread start, backspin to the click and the bolt run down target_turns by re-gripping.

Each trial draws from its own seed (pipebolt/campaign.py): hole offset uniform in a 5 mm disc,
tilt in [0, 1] deg, tool mass error +-10 %, sensor noise, cross-threading injected in 10 % of the
trials; the thread-start phase is uniform over a turn from the trial's simulator seed. Prints
the success rate of the clean trials (target: >= 99 %, each with 5 engaged turns), whether
every injected cross-thread was detected, the engaged turns, re-grips, backspin angle and the
largest contact force (target <= 15 N). The contact stiffness stays the simulator's default
(2e4 N/m) unless --contact-stiffness-range is available (the stiffness helper's campaign
option) and given.

Run: python bench/bench_fasten.py [--trials 30] [--workers 2] [--json out.json]. Prints
figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pipebolt.campaign import CampaignSpec, run_campaign
from pipebolt.settings import DEFAULT_CONFIG, load_config, with_updates


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--target-turns", type=float, default=5.0)
    ap.add_argument("--cross-thread-fraction", type=float, default=0.10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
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
    )

    def on_trial(done: int, total: int, row: dict) -> None:
        print(
            f"  {done:3d}/{total}  {row['result']:<14} turns {row.get('engaged_turns', 0):4.2f}  "
            f"regrips {row.get('regrips', 0)}  backspin "
            f"{row.get('thread_start_backspin_deg') or float('nan'):6.1f} deg  "
            f"peak {row['peak_force_N']:5.2f} N  x-thread {row['injected_cross_thread']}",
            flush=True,
        )

    r = run_campaign(app, spec, args.workers, on_trial)
    f = r.get("fasten") or {}
    print(f"\nfasten campaign: {r['trials']} trials, target {args.target_turns:g} turns")
    print(f"  success (clean trials)      {r['success_rate']:.3f}")
    print(f"  results                     {r['results']}")
    print(
        f"  cross-thread detected       {r['cross_thread_detected']} of "
        f"{r['injected_cross_thread']} (reported success: {r['cross_thread_reported_success']})"
    )
    print(f"  engaged turns (ok trials)   {f.get('engaged_turns_ok')}")
    print(f"  regrips                     {f.get('regrips')}")
    print(f"  backspin to the click [deg] {f.get('thread_start_backspin_deg')}")
    print(f"  peak contact force max [N]  {r['peak_force_N_max']:.2f}")
    print(f"  search time median [s]      {r['search_time_s']['median']}")
    print(f"  wall time [s]               {r['wall_time_s']:.0f}")
    if r["failures"]:
        print("  failures:", json.dumps(r["failures"], indent=2))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
