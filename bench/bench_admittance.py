"""Hot-path timing of the 1 ms cycle's admittance pieces: AdmittanceRule.step + command,
LowPass call, spiral position. Medians, each with its ratio to a 6-vector numpy add measured in
the same run.

Run: python bench/bench_admittance.py. Prints figures; asserts nothing.
"""

from __future__ import annotations

import itertools
import sys
import timeit
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from controller.admittance import AdmittanceGains, AdmittanceRule
from controller.filters import LowPass
from controller.spiral import ArchimedeanSpiral, ConstantSpeedSpiral

DT = 1e-3
SPRUNG = AdmittanceGains(np.full(6, 2.0), np.full(6, 50.0), np.full(6, 400.0))
# screwing: z force-controlled and rz torque-controlled (K = 0: folding every step)
SCREWING = AdmittanceGains(
    np.array([2.0, 2.0, 2.0, 0.05, 0.05, 0.05]),
    np.array([60.0, 60.0, 60.0, 1.0, 1.0, 0.5]),
    np.array([800.0, 800.0, 0.0, 20.0, 20.0, 0.0]),
)


def median_time_us(fn, number: int = 20000, repeat: int = 15) -> float:
    return 1e6 * float(np.median(timeit.repeat(fn, number=number, repeat=repeat))) / number


def rule_cycle(gains: AdmittanceGains, ramp_to: AdmittanceGains | None = None):
    rule = AdmittanceRule(gains, DT, np.full(6, 0.02), np.full(6, 0.05))
    if ramp_to is not None:
        rule.ramp_to(ramp_to, 1e9)  # stays in the ramp for the whole measurement
    error = np.array([1.0, -0.5, 5.0, 0.01, -0.02, 0.1])
    selected = np.ones(6, dtype=bool)
    oMref = pin.SE3(pin.exp3(np.array([3.1, 0.0, 0.0])), np.array([0.6, 0.0, 0.4]))

    def cycle() -> pin.SE3:
        rule.step(error, selected)
        return rule.command(oMref)

    return cycle


def main() -> None:
    a, b = np.ones(6), np.full(6, 2.0)
    baseline = median_time_us(lambda: a + b)
    lp = LowPass(20.0, DT)
    w = np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    lp(w)
    arch, const = ArchimedeanSpiral(0.0005, 1.0), ConstantSpeedSpiral(0.002, 0.005)
    ticks = itertools.count()  # advancing time, as the loop calls it
    rows = [
        ("step + command, sprung axes", rule_cycle(SPRUNG)),
        ("step + command, screwing (folds z, rz)", rule_cycle(SCREWING)),
        ("step + command, during a ramp", rule_cycle(SCREWING, ramp_to=SPRUNG)),
        ("LowPass(x)", lambda: lp(w)),
        ("ArchimedeanSpiral.position", lambda: arch.position(12.345)),
        ("ConstantSpeedSpiral.position, advancing t", lambda: const.position(next(ticks) * DT)),
    ]
    print(f"baseline: 6-vector numpy add, median {baseline:.3f} us")
    print(f"{'operation':<44}{'median us':>10}{'ratio':>8}")
    for name, fn in rows:
        t = median_time_us(fn)
        print(f"{name:<44}{t:>10.2f}{t / baseline:>8.1f}")


if __name__ == "__main__":
    main()
