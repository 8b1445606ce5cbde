"""Robustness to the contact stiffness: the full assembly (calibration skipped: the controller is
given the true payload) with the plate and thread stiffness swept from the simulator's default
2e4 N/m up to 1e6 N/m (a stiff arm on a steel flange). Prints, per stiffness, the result, the
largest contact force and the contact overshoot (largest Fz in the contact phase / 5 N), the Fz
RMS error while searching, the controller's touch-down stiffness estimate, and the ratio of the
peak force to the baseline (the default stiffness, same run). Several seeds; medians.

Run: python bench/bench_stiffness.py [--seeds 5]. Prints figures; asserts nothing.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from backends.sim.warmup import compile_kernels
from controller.assembly import Phase
from pipebolt.demo import quality_metrics
from pipebolt.rig import assemble, build_rig, give_true_payload, sim_config_for
from pipebolt.settings import load_config
from pipebolt.telemetry import phase_code

STIFFNESS_N_M = (2e4, 5e4, 1e5, 2e5, 3e5, 1e6)


def trial(app, k: float, seed: int) -> dict:
    a = sim_config_for(
        app,
        seed=seed,
        **{"contact.plate_stiffness_N_m": k, "contact.thread_axial_stiffness_N_m": k},
    )
    rig = build_rig(a, record=True)
    give_true_payload(rig)
    assemble(rig)
    rec = rig.recorder
    data, cols = rec.array(), rec.columns
    fz, ph = data[:, cols.index("fz")], data[:, cols.index("phase")]
    contact = fz[ph == phase_code(Phase.CONTACT)]
    fz_goal = app.controller.gains.desired_wrench[2]
    sm = rig.cycle.sm
    return {
        "result": sm.result.value,
        "peak_N": rig.peak_force,
        "overshoot": float(contact.max() / fz_goal) if len(contact) else float("nan"),
        "fz_rms": quality_metrics(rig).get("search_fz_rms_error_N"),
        "k_est": sm.metrics.get("contact_stiffness_N_m", float("nan")),
    }


def main() -> None:
    seeds = 5
    if "--seeds" in sys.argv:
        seeds = int(sys.argv[sys.argv.index("--seeds") + 1])
    compile_kernels()
    app = load_config()
    base_peak = None
    for k in STIFFNESS_N_M:
        rows = [trial(app, k, seed) for seed in range(1, seeds + 1)]
        peak = float(np.median([r["peak_N"] for r in rows]))
        base_peak = base_peak or peak
        over = np.nanmedian([r["overshoot"] for r in rows])
        rms = [r["fz_rms"] for r in rows if r["fz_rms"] is not None]
        k_est = float(np.nanmedian([r["k_est"] for r in rows]))
        n_ok = sum(r["result"] == "ok" for r in rows)
        others = sorted({r["result"] for r in rows} - {"ok"})
        results = f"ok {n_ok}/{len(rows)}" + (f" ({', '.join(others)})" if others else "")
        print(
            f"k = {k:8.0f} N/m: {results:<28} peak force median {peak:5.1f} N "
            f"({peak / base_peak:4.2f} x baseline)  contact overshoot {over:4.2f} x 5 N  "
            f"search Fz rms {np.median(rms) if rms else float('nan'):.3f} N  "
            f"estimated stiffness {k_est:8.0f} N/m"
        )


if __name__ == "__main__":
    main()
