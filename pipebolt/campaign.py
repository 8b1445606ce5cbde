"""Randomised trials of the whole calibrate + assemble cycle, spread over all cores or over a
dask.distributed cluster (campaign_dask.py).

Each trial draws, from its own seed: the hole offset (uniform in a disc), the hole tilt, the tool
mass error and the sensor noise level; a configurable fraction of trials gets cross-threading
injected, which must be detected (result cross_thread) and never reported as success. The
contact stiffness is the config's, or one value for all trials, or log-uniform in a range per
trial, drawn from a separate stream of the trial's seed (so the other draws stay those of a
campaign without it).
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import ExitStack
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
    contact_stiffness_N_m: float | None = None  # every trial's; None: the config's
    contact_stiffness_range: tuple[float, float] | None = None  # log-uniform per trial [N/m]

    def __post_init__(self) -> None:
        """Refuse a condition no trial can be drawn from (ValueError, naming the option)."""
        problems = spec_problems(self)
        if problems:
            raise ValueError("; ".join(problems))


def spec_problems(spec: CampaignSpec) -> list[str]:
    """What is wrong with a campaign's conditions, as the command's options name them."""
    out = []
    if spec.trials < 1:
        out.append(f"--trials {spec.trials}: must be >= 1")
    if not (0.0 <= spec.offset_radius_m < math.inf):
        out.append(
            f"--offset-radius-mm {spec.offset_radius_m * 1e3:g}: the hole offset disc's radius "
            "must be a finite number >= 0 [mm]"
        )
    if not 0.0 <= spec.max_tilt_deg <= 45.0:
        out.append(f"--max-tilt-deg {spec.max_tilt_deg:g}: the largest tilt must be in [0, 45] deg")
    if not 0.0 <= spec.mass_error < 1.0:
        out.append(
            f"--mass-error {spec.mass_error:g}: the tool mass error is a fraction in [0, 1) "
            "(0.1: +-10 %)"
        )
    if not 0.0 <= spec.cross_thread_fraction <= 1.0:
        out.append(
            f"--cross-thread-fraction {spec.cross_thread_fraction:g}: must be in [0, 1] "
            "(0.1: cross-threading injected in 10 % of the trials)"
        )
    lo, hi = spec.noise_scale
    if not 0.0 <= lo <= hi:
        out.append(f"noise_scale {spec.noise_scale}: must be 0 <= lo <= hi")
    return out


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
        **_stiffness(spec, i),
    }


def _stiffness(spec: CampaignSpec, i: int) -> dict:
    """The trial's contact stiffness overrides (none: the config's). The range draws from its
    own stream, [seed, i, 1]: the trial's other draws are those of a campaign without it."""
    from .cell_options import stiffness_overrides

    k = spec.contact_stiffness_N_m
    if spec.contact_stiffness_range is not None:
        lo, hi = spec.contact_stiffness_range
        rng = np.random.default_rng([spec.seed, i, 1])
        k = math.exp(rng.uniform(math.log(lo), math.log(hi)))
    return {} if k is None else stiffness_overrides(k)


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
        "contact_stiffness_N_m": app.sim.contact.plate_stiffness_N_m,
        "search_fz_rms_error_N": s.get("search_fz_rms_error_N"),
        "hole_offset_mm": s["hole_offset_mm"],
        "wall_time_s": s["wall_time_s"],
        "sim_time_s": s["sim_time_s"],
        **{k: s[k] for k in FASTEN_KEYS if k in s},  # fasten mode
    }


FASTEN_KEYS = ("regrips", "thread_start_backspin_deg", "engaged_turns", "bolt_left_in_hole")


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
        "search_fz_rms_error_N_max": max(
            (r["search_fz_rms_error_N"] for r in rows if r["search_fz_rms_error_N"] is not None),
            default=None,
        ),
        "contact_stiffness_N_m": {
            "min": min((r["contact_stiffness_N_m"] for r in rows), default=None),
            "max": max((r["contact_stiffness_N_m"] for r in rows), default=None),
        },
        "wall_time_s": wall_time_s,
        "injected_cross_thread": len(injected),
        "cross_thread_detected": sum(r["result"] == "cross_thread" for r in injected),
        "cross_thread_reported_success": sum(r["success"] for r in injected),
        "failures": [
            {k: r[k] for k in ("result", "reason", "hole_offset_mm", "contact_stiffness_N_m")}
            for r in clean
            if not r["success"]
        ][:20],
    }
    fasten = fasten_aggregate(rows)
    if fasten is not None:
        out["fasten"] = fasten
    return out


def run_campaign(
    app: AppConfig,
    spec: CampaignSpec,
    workers: int | None = None,
    progress=None,
    scheduler: str | None = None,
) -> dict:
    """The campaign's report. The trials run in `workers` local processes (default: all
    cores), or on the dask.distributed cluster of `scheduler` (tcp://HOST:8786; raises
    campaign_dask.ClusterError when it cannot). Either way the rows are aggregated in trial
    order: the report is the same for the same spec (wall times apart)."""
    noise = (app.sim.sensor.noise_force_N, app.sim.sensor.noise_torque_Nm)
    app_json = app.model_dump_json()
    jobs = [(app_json, trial_overrides(spec, i, noise)) for i in range(spec.trials)]
    rows: list[dict] = [{} for _ in jobs]
    with ExitStack() as stack:
        if scheduler is None:
            wall0 = time.perf_counter()
            done = local_trials(jobs, workers or os.cpu_count() or 1)
        else:
            from .campaign_dask import cluster_trials, connect

            client = stack.enter_context(connect(scheduler, app.controller.robot.dir))
            wall0 = time.perf_counter()
            done = cluster_trials(client, run_trial, jobs)
        for n, (i, row) in enumerate(done, 1):
            rows[i] = row
            if progress is not None:
                progress(n, spec.trials, row)
    report = aggregate(rows, time.perf_counter() - wall0)
    report["rows"] = rows  # per trial (the command writes them to --csv, not to the report)
    return report


def local_trials(jobs: list[tuple[str, dict]], workers: int) -> Iterator[tuple[int, dict]]:
    """(index, row) of run_trial(*job) for every job, in `workers` processes, as they end."""
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(run_trial, *job): i for i, job in enumerate(jobs)}
        for fut in as_completed(futures):
            yield futures[fut], fut.result()


def write_rows_csv(path, rows: list[dict]) -> None:
    """One line per trial: result, stiffness, search time, peak force, Fz RMS, offset."""
    import csv

    cols = (
        "result",
        "contact_stiffness_N_m",
        "search_time_s",
        "peak_force_N",
        "search_fz_rms_error_N",
        "injected_cross_thread",
        "hole_offset_mm",
        "reason",
    )
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow([r.get(c) for c in cols])
