"""Robustness to the contact stiffness: the per-stiffness table of issue 11.

The full assembly (calibration skipped: the controller is given the true payload) with the plate
and thread stiffness set to each of 2e4 (the simulator's default), 1e5, 3e5 and 1e6 N/m (a stiff
arm on a steel flange), several seeds each. Per stiffness, medians over the seeds:
- success (ok / trials, the other results named);
- peak contact force: the largest |force| of the run (filtered, as the demo's peak_force_N);
- touch-down peak: the largest Fz in the contact phase (filtered; the target is < 2 x 5 N);
- search Fz RMS: the RMS error of Fz against 5 N while sliding on the plate (as the demo's
  search_fz_rms_error_N; target <= 0.5 N);
- contact time: contact phase duration; the controller's stiffness estimate;
- screwing time: in the paper's one-turn mode screw_in + end_of_screwing; in fasten mode
  (--screw-mode fasten) the time to the target turns: from the first backspin (the hole found)
  to the end of the last screw_in, with the backspin to the click and every re-grip in it;
and the ratio of each median to the 2e4 row.

Run: python bench/bench_stiffness.py [--seeds 8] [--stiffness 2e4,1e6] [--workers 2]
     [--screw-mode fasten --target-turns 5 --thread-start random]   (issue 11's table)
     [--set contact.seek_speed_mps=0.002 ...]  (controller config overrides, to compare options)
Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from backends.sim.warmup import compile_kernels
from controller.assembly import Phase
from pipebolt.campaign_cmd import with_fasten_options
from pipebolt.demo import quality_metrics
from pipebolt.demo_cmd import add_fasten_options
from pipebolt.rig import build_rig, give_true_payload, paced_step, sim_config_for
from pipebolt.settings import load_config

STIFFNESS_N_M = (2e4, 1e5, 3e5, 1e6)


def with_controller(app, overrides: list[str]):
    """A copy of app with controller fields 'section.field=value' replaced (validated)."""
    if not overrides:
        return app
    data = app.controller.model_dump()
    for item in overrides:
        key, _, value = item.partition("=")
        section, _, field = key.partition(".")
        data[section][field] = float(value)
    ctrl = type(app.controller).model_validate(data)
    return app.model_copy(update={"controller": ctrl})


def trial(app, k: float, seed: int) -> dict:
    a = sim_config_for(
        app,
        seed=seed,
        **{"contact.plate_stiffness_N_m": k, "contact.thread_axial_stiffness_N_m": k},
    )
    rig = build_rig(a, record=True)
    give_true_payload(rig)
    cyc = rig.cycle
    sm = cyc.sm
    cyc.start_assembly()
    paced_step(rig)  # the first cycle's filtered wrench is not a contact force (rig.assemble)
    rig.track_peaks = True
    touch = 0.0
    t_end = rig.backend.t + 400.0
    while not sm.finished and rig.backend.t < t_end:
        paced_step(rig)
        if sm.phase == Phase.CONTACT:
            touch = max(touch, float(cyc.wrench_tool[2]))
    rig.track_peaks = False
    phases = sm.phases()
    spans = {p["name"]: (p["t_end"] or p["t_start"]) - p["t_start"] for p in phases}
    screw_s = spans.get("screw_in", float("nan")) + spans.get("end_of_screwing", 0.0)
    if app.controller.screw.mode == "fasten":
        screw_s = fasten_time(phases)
    return {
        "result": sm.result.value,
        "peak_N": rig.peak_force,
        "touch_N": touch,
        "fz_rms": quality_metrics(rig).get("search_fz_rms_error_N"),
        "contact_s": spans.get("contact", float("nan")),
        "search_s": sm.metrics.get("search_time_s", float("nan")),
        "screw_s": screw_s,
        "turns": sm.metrics.get("engaged_turns", sm.metrics.get("turns", float("nan"))),
        "regrips": sm.metrics.get("regrips", 0.0),
        "k_est": sm.metrics.get("contact_stiffness_N_m", float("nan")),
    }


def fasten_time(phases: list[dict]) -> float:
    """Fasten mode: from the first backspin to the end of the last screw_in [s] (NaN when
    there was none)."""
    starts = [p["t_start"] for p in phases if p["name"] == "backspin"]
    ends = [p["t_end"] for p in phases if p["name"] == "screw_in" and p["t_end"] is not None]
    return ends[-1] - starts[0] if starts and ends else float("nan")


def _median(rows: list[dict], key: str) -> float:
    vals = [r[key] for r in rows if r[key] is not None]
    return float(np.nanmedian(vals)) if vals else float("nan")


COLUMNS = ("peak_N", "touch_N", "fz_rms", "contact_s", "search_s", "screw_s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--stiffness", default=",".join(f"{k:g}" for k in STIFFNESS_N_M))
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    ap.add_argument("--workers", type=int, default=1, help="processes running the trials")
    add_fasten_options(ap)
    args = ap.parse_args()
    compile_kernels()
    app = with_fasten_options(with_controller(load_config(), args.set), args)
    fasten = app.controller.screw.mode == "fasten"
    print(
        f"mode {app.controller.screw.mode}, target {app.controller.screw.target_turns:g} turns, "
        f"thread start {app.sim.thread.start_phase}, seeds 1..{args.seeds}"
    )
    base: dict[str, float] | None = None
    print(
        f"{'k [N/m]':>9} {'success':<22} {'peak [N]':>13} {'touch-down [N]':>15} "
        f"{'search Fz rms [N]':>18} {'contact [s]':>12} {'search [s]':>12} "
        f"{'to target [s]' if fasten else 'screwing [s]':>13} {'k estimate':>11}"
    )
    pool = ProcessPoolExecutor(args.workers)
    for k in (float(s) for s in args.stiffness.split(",")):
        seeds = range(1, args.seeds + 1)
        rows = list(pool.map(trial, [app] * len(seeds), [k] * len(seeds), seeds))
        med = {c: _median(rows, c) for c in COLUMNS}
        base = base or med
        n_ok = sum(r["result"] == "ok" for r in rows)
        others = sorted({r["result"] for r in rows} - {"ok"})
        results = f"{n_ok}/{len(rows)}" + (f" ({', '.join(others)})" if others else "")
        cells = [f"{med[c]:6.3g} ({med[c] / base[c]:4.2f}x)" for c in COLUMNS]
        print(f"{k:9.3g} {results:<22} " + " ".join(f"{c:>15}" for c in cells), end="")
        print(f" {_median(rows, 'k_est'):11.3g}")
        worst = max(rows, key=lambda r: r["touch_N"])
        print(
            f"{'':9} worst touch-down {worst['touch_N']:.2f} N, "
            f"max search Fz rms {max((r['fz_rms'] or 0.0) for r in rows):.3f} N, "
            f"max peak {max(r['peak_N'] for r in rows):.2f} N, turns "
            f"{min(r['turns'] for r in rows):.2f}-{max(r['turns'] for r in rows):.2f}, "
            f"re-grips {min(r['regrips'] for r in rows):g}-{max(r['regrips'] for r in rows):g}"
        )
        for seed, r in zip(seeds, rows, strict=True):
            if r["result"] != "ok" or (r["fz_rms"] or 0.0) > 0.5:
                print(f"{'':9} seed {seed}: {r['result']}, search Fz rms {r['fz_rms']}")
    pool.shutdown()


if __name__ == "__main__":
    main()
