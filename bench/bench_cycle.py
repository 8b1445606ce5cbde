"""Control-cycle and demo speed.

1. One control cycle (compensation, FK + Jacobian, state machine, admittance, IK, safety) timed
   per call in each assembly phase on the simulator: p50 and p99 [us]. Baseline, measured in the
   same run: one Pinocchio forward-kinematics + Jacobian pass of the same arm (tool_state).
2. The simulator step (the plant side of the loop) the same way.
3. The headless demo: robot time / wall time (the real-time factor), and the same ratio for a
   baseline loop that only steps the simulator holding the arm still.

Run: python bench/bench_cycle.py [--quick]. Prints figures; asserts nothing.
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from backends.sim.warmup import compile_kernels
from pipebolt.demo import run_demo
from pipebolt.rig import build_rig, give_true_payload
from pipebolt.settings import load_config


def baseline_us(kin, q, n=20000) -> float:
    t = time.perf_counter()
    for _ in range(n):
        kin.clear_cache()  # time the forward pass, not the cache of the last result
        kin.tool_state(q)
    return (time.perf_counter() - t) / n * 1e6


def calibrated_rig(app):
    """A rig whose controller knows the true payload and sensor bias, as after the calibration
    motion (not timed here: bench_calibration covers it), so the timed run is a nominal one."""
    rig = build_rig(app, record=False)
    give_true_payload(rig)
    return rig


def cycle_times(app) -> tuple[dict, list, list, str]:
    rig = calibrated_rig(app)
    b, c = rig.backend, rig.cycle
    c.start_assembly()
    per_phase: dict[str, list] = defaultdict(list)
    ctrl, sim = [], []
    perf = time.perf_counter
    while b.t < 120.0:
        # the controller's figure includes its forward pass, as with a hardware backend (in
        # lockstep the simulator already ran it on the same q and the cycle reuses it)
        c.kin.clear_cache()
        t0 = perf()
        m = b.read()
        q = c.update(m)
        t1 = perf()
        b.write(q)
        t2 = perf()
        ctrl.append(t1 - t0)
        sim.append(t2 - t1)
        per_phase[c.sm.phase.value].append(t1 - t0)
        if c.sm.finished:
            break
    return per_phase, ctrl, sim, c.sm.result.value


def core_pipeline_times(app, n=20000) -> list:
    """Exactly the issue's list for one cycle: compensation, FK, Jacobian, admittance, IK, on
    live data from a run paused in screw_in (no state machine, no safety checks)."""
    import pinocchio as pin

    from controller.gravity import compensate
    from pipebolt.rig import run_until

    rig = calibrated_rig(app)
    c = rig.cycle
    c.start_assembly()
    run_until(rig, lambda: c.sm.phase.value == "screw_in", 60)
    run_until(rig, lambda: False, 0.5)
    m = rig.backend.read()
    kin, rule, filt, payload, sMt = c.kin, c.rule, c.filter, c.payload, c.sMt
    out, sel = c.sm.out, c._selected
    ik = app.controller.ik
    times = []
    perf = time.perf_counter
    for _ in range(n):
        kin.clear_cache()  # the same q every time: time the forward pass, not the cache
        t0 = perf()
        oMtool, oMsensor, J = kin.tool_state(m.q)
        w = sMt.actInv(pin.Force(compensate(m.wrench_raw, oMsensor.rotation, payload))).vector
        w = filt(w)
        rule.step(out.wrench_desired - w, sel)
        oMcmd = rule.command(out.oMref)
        kin.ik_step_from(m.q, oMtool, J, oMcmd, ik.damping, ik.max_step_rad)
        times.append(perf() - t0)
    return times


def us(x, p):
    return float(np.percentile(np.asarray(x) * 1e6, p))


def main() -> None:
    quick = "--quick" in sys.argv
    # numba compiles the simulator's kernels once per source version (cached on disk): not timed
    print(f"simulator kernels compiled or loaded in {compile_kernels():.1f} s (not timed below)")
    app = load_config()
    rig = build_rig(app, record=False)
    base = baseline_us(rig.kin, rig.backend.read().q.copy())
    per_phase, ctrl, sim, result = cycle_times(app)
    core = core_pipeline_times(app)
    print(f"baseline tool_state (FK + Jacobian): {base:.2f} us")
    print(
        f"core pipeline (compensation, FK, Jacobian, admittance, IK): p50 {us(core, 50):.1f} us  "
        f"p99 {us(core, 99):.1f} us  ({us(core, 50) / base:.1f} x baseline)   [target p50 <= 30, p99 <= 100]"
    )
    print(
        f"full cycle (+ state machine, safety, bookkeeping): p50 {us(ctrl, 50):.1f} us  p99 {us(ctrl, 99):.1f} us  "
        f"(p50 = {us(ctrl, 50) / base:.1f} x baseline)   [target p50 <= 30, p99 <= 100]"
    )
    print(f"  per phase, from one assembly (result: {result}):")
    for name, xs in per_phase.items():
        print(f"  {name:<16} n={len(xs):6d}  p50 {us(xs, 50):6.1f} us  p99 {us(xs, 99):6.1f} us")
    print(
        f"simulator step: p50 {us(sim, 50):.1f} us  p99 {us(sim, 99):.1f} us "
        f"({us(sim, 50) / base:.1f} x baseline)"
    )
    if quick:
        return
    # the headless demo's real-time factor, and a hold-still simulator loop as its baseline
    factors = []
    for seed in (1, 2, 3):
        sim = app.sim.model_copy(update={"seed": seed})
        s = run_demo(app.model_copy(update={"sim": sim}), None)
        factors.append(s["sim_time_s"] / s["wall_time_s"])
    rig = build_rig(app, record=False)
    b = rig.backend
    q = b.read().q.copy()
    t0 = time.perf_counter()
    while b.t < 10.0:
        b.read()
        b.write(q)
    hold = 10.0 / (time.perf_counter() - t0)
    med = float(np.median(factors))
    print(
        f"headless demo real-time factor: median {med:.1f} x over 3 seeds "
        f"({', '.join(f'{f:.1f}' for f in factors)})   [target >= 30]"
    )
    print(
        f"  baseline, simulator alone holding still: {hold:.1f} x real time; demo / baseline "
        f"= {med / hold:.2f}"
    )


if __name__ == "__main__":
    main()
