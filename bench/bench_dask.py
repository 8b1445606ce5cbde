"""Trials per second of a campaign: local processes vs a Dask LocalCluster on this machine.

The same trials (seed 0) each round: `run_campaign(workers=2)` (a ProcessPoolExecutor, started
per campaign as `pipebolt campaign` does) and `run_campaign(scheduler=...)` on a LocalCluster of
2 worker processes with one thread each, started once before the rounds (as a cluster that is
already running). Checks that both reports are the same (wall time apart). Prints the median
trials per second of each (from the report's wall_time_s) and their ratio.

Run: python bench/bench_dask.py [--trials 8] [--rounds 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from distributed import LocalCluster

from pipebolt.campaign import CampaignSpec, run_campaign
from pipebolt.settings import load_config


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=8)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args()
    app, spec = load_config(), CampaignSpec(trials=args.trials, seed=0)
    rates: dict[str, list[float]] = {"local": [], "dask": []}
    t0 = time.perf_counter()
    with LocalCluster(
        n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        print(f"LocalCluster up in {time.perf_counter() - t0:.1f} s", flush=True)
        for r in range(args.rounds):
            local = run_campaign(app, spec, workers=2)
            dask = run_campaign(app, spec, scheduler=cluster.scheduler_address)
            same = {k: v for k, v in local.items() if k != "wall_time_s"} == {
                k: v for k, v in dask.items() if k != "wall_time_s"
            }
            assert same, (local, dask)
            rates["local"].append(spec.trials / local["wall_time_s"])
            rates["dask"].append(spec.trials / dask["wall_time_s"])
            print(
                f"round {r + 1}: local {rates['local'][-1]:.3f} trials/s, "
                f"dask {rates['dask'][-1]:.3f} trials/s, same report: {same}",
                flush=True,
            )
    local_med, dask_med = (statistics.median(rates[k]) for k in ("local", "dask"))
    print(f"{spec.trials} trials x {args.rounds} rounds, 2 workers each, this machine")
    print(f"local processes: median {local_med:.3f} trials/s")
    print(f"Dask LocalCluster: median {dask_med:.3f} trials/s")
    print(f"ratio dask/local: {dask_med / local_med:.2f}")


if __name__ == "__main__":
    main()
