"""Stop latency through a real controller process: from sending `stop` on the link to the
cycle that applied it (the controller reports that cycle's CLOCK_MONOTONIC time; both processes
read the same clock). Baseline in the same run: the link round trip of `status`. Also the
loop's overrun fraction while idle, calibrating and assembling.

Run: python bench/bench_stop_latency.py [--stops 200]. Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # helpers.py

from helpers import start_controller

from pipebolt.link import LinkClient


def pct(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, round(q / 100 * (len(v) - 1)))]


async def loop_window(c: LinkClient, seconds: float) -> dict:
    """Overrun fraction and rate over a window, from two status replies."""
    a = (await c.request("status"))["data"]["loop"]
    await asyncio.sleep(seconds)
    b = (await c.request("status"))["data"]
    n = b["loop"]["cycles"] - a["cycles"]
    return {
        "overrun_fraction": (b["loop"]["overruns"] - a["overruns"]) / max(1, n),
        "rate_hz": n / seconds,
        "p99_cycle_us": b["loop"]["p99_cycle_us"],
        "max_cycle_us": b["loop"]["max_cycle_us"],
        "state": b["state"],
    }


async def stop_latencies(c: LinkClient, n: int, running: bool) -> list[float]:
    out = []
    for _ in range(n):
        if running:
            await c.request("reset")
            await c.request("start", timeout=10)
            await asyncio.sleep(0.05)
        t0 = time.monotonic()
        r = await c.request("stop")
        out.append(1e3 * (r["data"]["applied_monotonic"] - t0))
        await asyncio.sleep(0.002)
    return out


async def bench(url: str, stops: int) -> dict:
    async with LinkClient(url) as c:
        assert await c.wait_connected(10), c.last_error
        rtt = []
        for _ in range(stops):
            t0 = time.perf_counter()
            await c.request("status")
            rtt.append(1e3 * (time.perf_counter() - t0))
        idle = await loop_window(c, 3.0)
        idle_stops = await stop_latencies(c, stops, running=False)
        run_stops = await stop_latencies(c, max(10, stops // 10), running=True)
        await c.request("reset")
        await c.request("start", timeout=10)
        calibrating = await loop_window(c, 5.0)
        while (await c.request("status"))["data"]["state"] == "calibrating":
            await asyncio.sleep(0.2)
        running = await loop_window(c, 5.0)  # the assembly: approach, contact, search ...
        await c.request("stop")
        return {
            "rtt": rtt,
            "idle": idle,
            "calibrating": calibrating,
            "running": running,
            "idle_stops": idle_stops,
            "run_stops": run_stops,
            "priority": (await c.request("status"))["data"]["priority"],
        }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stops", type=int, default=200)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        proc, url = start_controller(d)
        try:
            r = asyncio.run(bench(url, args.stops))
        finally:
            proc.terminate()
            proc.wait(20)
    base = statistics.median(r["rtt"])
    print(f"controller loop priority: {r['priority']}")
    print(
        f"baseline: link round trip of status   p50 {base:.3f} ms  p99 {pct(r['rtt'], 99):.3f} ms"
    )
    for name, lat in (("stop, idle   ", r["idle_stops"]), ("stop, running", r["run_stops"])):
        p50, p99 = statistics.median(lat), pct(lat, 99)
        print(
            f"{name} (n={len(lat):3d}): send -> applied cycle  p50 {p50:.3f} ms  "
            f"p99 {p99:.3f} ms  (x{p50 / base:.2f} / x{p99 / base:.2f} of the status p50)"
        )
    for name in ("idle", "calibrating", "running"):
        w = r[name]
        print(
            f"loop {name:11s}: overrun fraction {w['overrun_fraction']:.4f}  rate "
            f"{w['rate_hz']:.0f} Hz  p99 cycle {w['p99_cycle_us']:.0f} us  "
            f"max {w['max_cycle_us']:.0f} us  ({w['state']})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
