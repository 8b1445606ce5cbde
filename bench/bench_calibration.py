"""Payload identification accuracy (least squares vs the paper's six-point) and compensate() time.

Run: python bench/bench_calibration.py [--seeds 200]. Prints figures; asserts nothing.
Least squares uses 12 well-spread poses; six-point uses its own 6 axis-aligned poses (random yaw),
so the comparison is at equal noise, not equal number of samples; "lstsq (same 6)" runs least
squares on the six-point samples for the equal-sample comparison.
"""

from __future__ import annotations

import argparse
import sys
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from controller.calibration import (
    identify_lstsq,
    identify_six_point,
    six_point_orientations,
    spread_orientations,
    synthetic_samples,
)
from controller.gravity import PayloadParams, compensate

TRUTH = PayloadParams(1.2, (0.002, -0.003, 0.045), (1.5, -2.0, 3.0), (0.05, -0.03, 0.02))
NOISE_F, NOISE_T = 0.03, 0.001  # Axia80-level noise std [N], [N*m]
N_POSES = 12


def errors(params: PayloadParams) -> tuple[float, float, float, float]:
    """mass error [%], com error [mm], max force bias error [N], max torque bias error [N*m]."""
    return (
        100.0 * abs(params.mass_kg - TRUTH.mass_kg) / TRUTH.mass_kg,
        1e3 * float(np.linalg.norm(params.com_m - TRUTH.com_m)),
        float(np.abs(params.force_bias_N - TRUTH.force_bias_N).max()),
        float(np.abs(params.torque_bias_Nm - TRUTH.torque_bias_Nm).max()),
    )


def accuracy(seeds: int) -> dict[str, np.ndarray]:
    out: dict[str, list] = {"lstsq (12 poses)": [], "six-point (6 poses)": [], "lstsq (same 6)": []}
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        rots = spread_orientations(N_POSES, rng)
        raw = synthetic_samples(rots, TRUTH, NOISE_F, NOISE_T, rng)
        out["lstsq (12 poses)"].append(errors(identify_lstsq(rots, raw).params))
        rots6 = six_point_orientations(rng)
        raw6 = synthetic_samples(rots6, TRUTH, NOISE_F, NOISE_T, rng)
        out["six-point (6 poses)"].append(errors(identify_six_point(rots6, raw6).params))
        out["lstsq (same 6)"].append(errors(identify_lstsq(rots6, raw6).params))
    return {k: np.array(v) for k, v in out.items()}


def median_time_us(fn, number: int = 20000, repeat: int = 15) -> float:
    return 1e6 * float(np.median(timeit.repeat(fn, number=number, repeat=repeat))) / number


def timing() -> tuple[float, float]:
    rng = np.random.default_rng(0)
    R = spread_orientations(1, rng)[0]
    raw = synthetic_samples(R[None], TRUTH, NOISE_F, NOISE_T, rng)[0]
    v = rng.normal(size=3)
    baseline = median_time_us(lambda: R.T @ v)
    return median_time_us(lambda: compensate(raw, R, TRUTH)), baseline


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=200)
    seeds = parser.parse_args().seeds
    print(f"payload identification, {seeds} seeds, noise std {NOISE_F} N / {NOISE_T} N*m")
    print(f"{'method':<22}{'':>8}{'mass %':>10}{'com mm':>10}{'b_f N':>10}{'b_t N*m':>10}")
    for name, errs in accuracy(seeds).items():
        for label, q in (("median", 50), ("p95", 95)):
            m, c, bf, bt = np.percentile(errs, q, axis=0)
            print(f"{name:<22}{label:>8}{m:>10.4f}{c:>10.4f}{bf:>10.4f}{bt:>10.5f}")
    t_comp, t_base = timing()
    print(
        f"compensate(): median {t_comp:.2f} us; baseline R.T @ v {t_base:.2f} us; "
        f"ratio {t_comp / t_base:.2f}"
    )


if __name__ == "__main__":
    main()
