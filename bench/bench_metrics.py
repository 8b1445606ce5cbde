"""Scrape time of GET /metrics against a real `pipebolt serve` (simulator, idle, 100 runs in
the run store), next to GET /api/v1/status, which a scrape includes (one controller round trip).

Run: python bench/bench_metrics.py [--scrapes 200]. Prints medians, p99 and the ratio.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # helpers.py

import httpx
from helpers import Served

from pipebolt.runstore import RunStore

TOKEN = "bench-metrics-token-0123456789"
RUNS = 100


def pct(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, round(q / 100 * (len(v) - 1)))]


def timed(http: httpx.Client, path: str, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        r = http.get(path)
        out.append(time.perf_counter() - t0)
        assert r.status_code == 200, r.text
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scrapes", type=int, default=200)
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-metrics-") as d:
        with RunStore(Path(d) / "runs.sqlite") as store:
            for i in range(RUNS):
                run = store.create_run({"seed": i})
                result = ("ok", "hole_not_found", "jam")[i % 3]
                store.finish_run(run, "finished", result, result == "ok", {}, None)
        served = Served(Path(d), TOKEN)
        headers = {"Authorization": f"Bearer {TOKEN}"}
        try:
            with httpx.Client(base_url=served.url, headers=headers, timeout=10.0) as http:
                size = len(http.get("/metrics").content)
                metrics, status = [], []
                for _ in range(5):  # interleaved, so that both see the same load
                    metrics += timed(http, "/metrics", args.scrapes // 5)
                    status += timed(http, "/api/v1/status", args.scrapes // 5)
        finally:
            served.close()
    m, s = statistics.median(metrics), statistics.median(status)
    print(f"GET /metrics: {len(metrics)} scrapes, {size} bytes")
    print(f"  median {m * 1e3:.2f} ms, p99 {pct(metrics, 99) * 1e3:.2f} ms")
    print(f"GET /api/v1/status: median {s * 1e3:.2f} ms, p99 {pct(status, 99) * 1e3:.2f} ms")
    print(f"ratio metrics/status (medians): {m / s:.2f}")


if __name__ == "__main__":
    main()
