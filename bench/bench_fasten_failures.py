"""Fasten mode's failures in the simulator (docs/fastening.md), measured: cross-threading and
jams injected at the first turn and after re-grips, a gripper too weak for the thread, force
caps in the backspin and through the release. Per case: the result, the re-grips before the
failure came, how far past the injected damage it was caught, how far it was backed out, the
gripper and the thread at the retract's start, and the peak forces (filtered, raw, retract).

    python bench/bench_fasten_failures.py [--contact-stiffness N_PER_M] [--target-turns 5]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from controller.assembly import Phase, Result  # noqa: E402
from pipebolt.rig import build_rig, give_true_payload, step  # noqa: E402
from pipebolt.settings import load_config, with_updates  # noqa: E402

CROSS = {"cross_thread": True}
WEAK = {"gripper": {"holding_force_N": 10.0}}  # 0.06 N*m of holding torque
SPIKE = {"sensor_spike": True}

# (name, seed, sim faults, sim extra, screw extra, the injected angle [rad] or None)
CASES = [
    ("cross-thread, first turn", 2, {**CROSS, "cross_thread_after_rad": 0.0}, {}, {}, 0.0),
    ("cross-thread after 8 rad (1 regrip)", 2, {**CROSS, "cross_thread_after_rad": 8.0}, {}, {}, 8.0),
    ("cross-thread after 14 rad (2 regrips)", 2, {**CROSS, "cross_thread_after_rad": 14.0}, {}, {}, 14.0),
    ("jam at 1 rad", 5, {"jam": True, "jam_after_rad": 1.0}, {}, {}, 1.0),
    ("jam at 8 rad (1 regrip)", 5, {"jam": True, "jam_after_rad": 8.0}, {}, {}, 8.0),
    ("cross-thread after 8 rad, on_failure=release", 2, {**CROSS, "cross_thread_after_rad": 8.0}, {}, {"on_failure": "release"}, 8.0),
    ("jam at 1 rad, 10 N gripper (slips)", 5, {"jam": True, "jam_after_rad": 1.0}, WEAK, {}, 1.0),
    ("jam at 8 rad, 10 N gripper (slips)", 5, {"jam": True, "jam_after_rad": 8.0}, WEAK, {}, 8.0),
    ("force cap in the backspin (1 sample, +300 N)", 2, {**SPIKE, "fault_at": "backspin", "fault_delay_s": 0.2}, {}, {}, None),
    ("force cap all through the release (250 samples)", 2, {**SPIKE, "fault_at": "screw_in", "fault_delay_s": 1.0, "spike_samples": 250}, {}, {}, None),
]  # fmt: skip


def run_case(app, seed, faults, sim_extra, screw_extra, target_turns, stiffness):
    sim = {"seed": seed, "thread": {"start_phase": "random"}, "faults": faults, **sim_extra}
    if stiffness is not None:
        sim["contact"] = {"plate_stiffness_N_m": stiffness, "thread_axial_stiffness_N_m": stiffness}
    screw = {"mode": "fasten", "target_turns": target_turns, **screw_extra}
    a = app.model_copy(
        update={
            "sim": with_updates(app.sim, sim),
            "controller": with_updates(app.controller, {"screw": screw}),
        }
    )
    rig = build_rig(a, record=False)
    give_true_payload(rig)
    sm, b = rig.cycle.sm, rig.backend
    rig.cycle.start_assembly()
    step(rig)
    rig.track_peaks = True
    raw = retract_raw = 0.0
    turned_fail = math.nan
    regrips_before = 0
    retract = None
    prev = None
    while not sm.finished and b.t < 400.0:
        step(rig)
        f = float(np.linalg.norm(rig.cycle.wrench_raw_tool[:3]))
        raw = max(raw, f)
        if sm.phase == Phase.RETRACT:
            retract_raw = max(retract_raw, f)
        if sm.result != Result.NONE and math.isnan(turned_fail):
            turned_fail, regrips_before = sm.turned, sm.fasten.regrips
        if sm.phase != prev and sm.phase == Phase.RETRACT and retract is None:
            retract = (b.gripper.closed, bool(b.truth()["engaged"]))
        prev = sm.phase
    names = [p["name"] for p in sm.phases()]
    return {
        "result": sm.result.value,
        "path": " > ".join(_after_failure(names)),
        "regrips_before": regrips_before,
        "turned_fail": turned_fail,
        "backed_out": sm.metrics.get("backed_out_turns", 0.0),
        "retract": retract,
        "left": sm.metrics.get("bolt_left_in_hole") == 1.0,
        "peak": math.sqrt(rig.peak_force_sq),
        "raw": raw,
        "retract_raw": retract_raw,
        "slip": b.truth()["gripper_slip_rad"],
        "sim_t": b.t,
    }


def _after_failure(names: list[str]) -> list[str]:
    """The phases from the one the failure came in (the last screw_in or backspin) on."""
    for i in range(len(names) - 1, -1, -1):
        if names[i] in ("screw_in", "backspin") and (i + 1 < len(names)):
            nxt = names[i + 1]
            if nxt in ("back_out", "release", "retract"):
                return names[i:]
    return names[-4:]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--contact-stiffness", type=float, default=None, help="[N/m]; default 2e4")
    p.add_argument("--target-turns", type=float, default=5.0)
    args = p.parse_args()
    app = load_config()
    print(
        "| case | result | phases from the failure | regrips before | caught past the damage "
        "[rad] | backed out [turns] | at retract: gripper, thread | bolt left | peak F filt / raw "
        "/ retract [N] | slip [rad] | sim [s] |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    for name, seed, faults, sim_extra, screw_extra, at in CASES:
        r = run_case(
            app, seed, faults, sim_extra, screw_extra, args.target_turns, args.contact_stiffness
        )
        past = "-" if at is None else f"{r['turned_fail'] - at:.2f}"
        ret = (
            "-"
            if r["retract"] is None
            else (
                f"{'closed' if r['retract'][0] else 'open'}, "
                f"{'engaged' if r['retract'][1] else 'free'}"
            )
        )
        print(
            f"| {name} | {r['result']} | {r['path']} | {r['regrips_before']} | {past} | "
            f"{r['backed_out']:.2f} | {ret} | {'yes' if r['left'] else 'no'} | "
            f"{r['peak']:.2f} / {r['raw']:.1f} / {r['retract_raw']:.2f} | {r['slip']:.2f} | "
            f"{r['sim_t']:.1f} |",
            flush=True,
        )
    print(f"\n{len(CASES)} cases in {time.perf_counter() - t0:.0f} s of wall time")


if __name__ == "__main__":
    main()
