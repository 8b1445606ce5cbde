"""Randomised trials of the whole calibrate + assemble cycle, spread over all cores.

Each trial draws, from its own seed: the hole offset (uniform in a disc), the hole tilt, the tool
mass error and the sensor noise level; a configurable fraction of trials gets cross-threading
injected, which must be detected (result cross_thread) and never reported as success.
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

import numpy as np

from .settings import AppConfig, with_updates


@dataclass(frozen=True)
class CampaignSpec:
    trials: int = 200
    seed: int = 0
    offset_radius_m: float = 0.005
    max_tilt_deg: float = 1.0
    mass_error: float = 0.10
    noise_scale: tuple[float, float] = (0.5, 1.5)
    cross_thread_fraction: float = 0.0


def trial_overrides(spec: CampaignSpec, i: int, base_noise: tuple[float, float]) -> dict:
    rng = np.random.default_rng([spec.seed, i])
    r = spec.offset_radius_m * math.sqrt(rng.uniform())
    a = rng.uniform(0, 2 * math.pi)
    noise = rng.uniform(*spec.noise_scale)
    cross = bool(rng.uniform() < spec.cross_thread_fraction)
    return {
        "seed": int(rng.integers(2**31)),
        "uncertainty": {
            "hole_offset_m": [r * math.cos(a), r * math.sin(a), 0.0],
            "tilt_deg": float(rng.uniform(0, spec.max_tilt_deg)),
        },
        "payload": {"mass_error": float(rng.uniform(-spec.mass_error, spec.mass_error))},
        "sensor": {
            "noise_force_N": base_noise[0] * noise,
            "noise_torque_Nm": base_noise[1] * noise,
        },
        "faults": {"cross_thread": cross},
    }


def run_trial(app_json: str, overrides: dict) -> dict:
    """One trial in a worker process (AppConfig travels as JSON)."""
    from .demo import run_demo

    app = AppConfig.model_validate_json(app_json)
    app = app.model_copy(update={"sim": with_updates(app.sim, overrides)})
    s = run_demo(app, None)
    return {
        "success": s["success"],
        "result": s["result"],
        "reason": s["reason"],
        "search_time_s": s["search_time_s"],
        "peak_force_N": s["peak_force_N"],
        "injected_cross_thread": overrides["faults"]["cross_thread"],
        "hole_offset_mm": s["hole_offset_mm"],
        "wall_time_s": s["wall_time_s"],
        "sim_time_s": s["sim_time_s"],
        **{k: s[k] for k in FASTEN_KEYS if k in s},  # fasten mode
    }


FASTEN_KEYS = ("regrips", "thread_start_backspin_deg", "engaged_turns")


def fasten_aggregate(rows: list[dict]) -> dict | None:
    """Fasten mode: engaged turns, re-grips and backspin over the trials (None otherwise)."""
    rows = [r for r in rows if "regrips" in r]
    if not rows:
        return None
    ok = [r for r in rows if r["success"]]
    back = [r["thread_start_backspin_deg"] for r in rows if r["thread_start_backspin_deg"]]

    def stats(v):
        return {"min": min(v), "median": float(np.median(v)), "max": max(v)} if v else None

    return {
        "engaged_turns_ok": stats([r["engaged_turns"] for r in ok]),
        "regrips": stats([r["regrips"] for r in rows]),
        "thread_start_backspin_deg": stats(back),
    }


def aggregate(rows: list[dict], wall_time_s: float) -> dict:
    n = len(rows)
    clean = [r for r in rows if not r["injected_cross_thread"]]
    injected = [r for r in rows if r["injected_cross_thread"]]
    times = [r["search_time_s"] for r in rows if r["success"] and r["search_time_s"] is not None]
    out = {
        "trials": n,
        "success_rate": sum(r["success"] for r in clean) / len(clean) if clean else None,
        "results": dict(Counter(r["result"] for r in rows)),
        "search_time_s": {
            "median": float(np.median(times)) if times else None,
            "p95": float(np.percentile(times, 95)) if times else None,
        },
        "peak_force_N_max": max((r["peak_force_N"] for r in rows), default=None),
        "wall_time_s": wall_time_s,
        "injected_cross_thread": len(injected),
        "cross_thread_detected": sum(r["result"] == "cross_thread" for r in injected),
        "cross_thread_reported_success": sum(r["success"] for r in injected),
        "failures": [
            {k: r[k] for k in ("result", "reason", "hole_offset_mm")}
            for r in clean
            if not r["success"]
        ][:20],
    }
    fasten = fasten_aggregate(rows)
    if fasten is not None:
        out["fasten"] = fasten
    return out


def run_campaign(
    app: AppConfig, spec: CampaignSpec, workers: int | None = None, progress=None
) -> dict:
    workers = workers or os.cpu_count() or 1
    noise = (app.sim.sensor.noise_force_N, app.sim.sensor.noise_torque_Nm)
    app_json = app.model_dump_json()
    wall0 = time.perf_counter()
    rows: list[dict] = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [
            pool.submit(run_trial, app_json, trial_overrides(spec, i, noise))
            for i in range(spec.trials)
        ]
        for fut in as_completed(futures):
            rows.append(fut.result())
            if progress is not None:
                progress(len(rows), spec.trials, rows[-1])
    return aggregate(rows, time.perf_counter() - wall0)
