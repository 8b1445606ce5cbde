"""Stop latency: from the REST request (POST /api/v1/stop) to the control cycle that applied it,
through a real `pipebolt serve` (web server + controller process, loopback), stage by stage.

Every process reads the same CLOCK_MONOTONIC: the bench stamps the request, the web server's
side is stamped by bench/stop_trace.py (the server runs under it: socket read, ASGI call, link
request, link frame written), the controller reports when its link read the frame
(`received_monotonic`), when the flag was set (`requested_monotonic`) and the cycle that applied
it (`applied_monotonic`). Scenarios, in the same run: no clients; the console with one headless
Chromium on the dashboard (3D view embedded: the telemetry websocket, viser, the viz thread).
Baseline measured in the same run: the round trip of GET /api/v1/status.

    python bench/bench_stop_latency.py [--stops 300] [--quick] [--repo DIR] [--link]

--repo DIR: the checkout whose `pipebolt serve` is measured (default: this one; e.g. an export
of main for the figures before a change). --link: also the link alone (a LinkClient straight to
the controller process, no web server) and the loop's overrun fraction while idle, calibrating
and assembling. Prints figures; asserts nothing. Needs /usr/bin/chromium for the browser.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import shutil
import statistics
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # helpers.py

from helpers import CHROMIUM, SERVE, Served, launch_chromium, start_controller

from pipebolt.link import LinkClient

BENCH = Path(__file__).resolve().parent
TOKEN = "bench-stop-token-0123"
# (name, start key, end key): client c0, server stop_trace.py keys, controller reply keys
STAGES = [
    ("client -> server socket read", "c0", "rx"),
    ("HTTP parse -> ASGI app", "rx", "asgi"),
    ("ASGI -> link request", "asgi", "link_req"),
    ("link request -> frame written", "link_req", "link_sent"),
    ("frame written -> controller read", "link_sent", "received_monotonic"),
    ("controller read -> flag set", "received_monotonic", "requested_monotonic"),
    ("flag set -> applied cycle", "requested_monotonic", "applied_monotonic"),
    ("TOTAL request -> applied cycle", "c0", "applied_monotonic"),
    ("(reply: applied -> client)", "applied_monotonic", "c1"),
]


def pct(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, round(q / 100 * (len(v) - 1)))]


def post(url: str, method: str = "POST") -> tuple[int, dict, dict]:
    """(status, JSON body, stamps) of one request, stamps c0 (before) and c1 (after) included."""
    req = urllib.request.Request(url, data=b"" if method == "POST" else None, method=method)
    req.add_header("Authorization", f"Bearer {TOKEN}")
    t: dict = {"c0": time.monotonic()}
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            code, body, trace = r.status, json.loads(r.read() or b"{}"), r.headers["x-stop-trace"]
    except urllib.error.HTTPError as e:
        code, body, trace = e.code, json.loads(e.read() or b"{}"), None
    t["c1"] = time.monotonic()
    t.update(json.loads(trace) if trace else {})
    data = body.get("data") if isinstance(body, dict) else None
    for key in ("received_monotonic", "requested_monotonic", "applied_monotonic"):
        if isinstance(data, dict) and isinstance(data.get(key), float):
            t[key] = data[key]
    return code, body, t


def stops(api: str, n: int, rng: random.Random, running: bool = False) -> dict:
    """n stops (each after a status GET, the baseline) at random phases; running: each one
    ~0.1-0.3 s into a fresh run (reset, start; the arm moving through the calibration)."""
    traces, status_ms = [], []
    for _ in range(n):
        if running:
            post(f"{api}/reset")
            post(f"{api}/start")
            time.sleep(rng.uniform(0.1, 0.3))
        _, _, t = post(f"{api}/status", "GET")
        status_ms.append(1e3 * (t["c1"] - t["c0"]))
        time.sleep(rng.uniform(0.005, 0.03))
        code, body, t = post(f"{api}/stop")
        if code == 200 and body["data"].get("applied"):
            traces.append(t)
        else:
            print(f"  stop answered {code}: {body}", file=sys.stderr)
        time.sleep(rng.uniform(0.005, 0.03))
    return {"traces": traces, "status_ms": status_ms}


def stage_table(name: str, r: dict) -> list[str]:
    base = statistics.median(r["status_ms"])
    base99 = pct(r["status_ms"], 99)
    lines = [f"{name}: n={len(r['traces'])} stops; GET /status round trip (baseline) "
             f"p50 {base:.2f} ms p99 {base99:.2f} ms"]  # fmt: skip
    for label, a, b in STAGES:
        v = [1e3 * (t[b] - t[a]) for t in r["traces"] if a in t and b in t]
        if not v:
            lines.append(f"  {label:34s}      (not measured)")
            continue
        p50, p99 = statistics.median(v), pct(v, 99)
        extra = f"   x{p50 / base:.2f} / x{p99 / base99:.2f} of status" if "TOTAL" in label else ""
        lines.append(
            f"  {label:34s} p50 {p50:7.3f} ms  p99 {p99:7.3f} ms  max {max(v):7.3f}{extra}"
        )
    return lines


def rest_bench(repo: Path, n: int, n_running: int, browser: bool, old: bool) -> list[str]:
    data = Path(tempfile.mkdtemp(prefix="pipebolt-stopbench-"))
    template = SERVE.replace("-m pipebolt.cli", str(BENCH / "stop_trace.py"))
    os.environ["STOP_TRACE_OLD"] = "1" if old else "0"
    served = Served(data, TOKEN, template=template, timeout=120.0, cwd=repo)
    rng = random.Random(9)
    path = "old path (FastAPI route, 5 ms switch interval)" if old else "as committed"
    out: list[str] = [f"== pipebolt serve from {repo}, {path}"]
    try:
        api = served.api
        post(f"{api}/stop")  # warm up: connections, first stop
        out += stage_table("no clients, idle", stops(api, n, rng))
        if n_running:
            out += stage_table("no clients, running", stops(api, n_running, rng, running=True))
        if browser and Path(CHROMIUM).exists():
            from playwright.sync_api import sync_playwright

            with sync_playwright() as p:
                chromium = launch_chromium(p)
                page = chromium.new_page()
                page.goto(f"{served.url}/")
                page.wait_for_timeout(4000)  # telemetry websocket and the 3D view up
                out += stage_table("console + one Chromium, idle", stops(api, n, rng))
                if n_running:
                    r = stops(api, n_running, rng, running=True)
                    out += stage_table("console + one Chromium, running", r)
                chromium.close()
        elif browser:
            out.append(f"console + one browser: skipped, {CHROMIUM} not found")
    finally:
        served.close()
        shutil.rmtree(data, ignore_errors=True)
    return out


# ---- the link alone (no web server) ------------------------------------------------------------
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


async def link_stops(c: LinkClient, n: int, running: bool) -> list[float]:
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


async def link_bench_async(url: str, n: int) -> dict:
    async with LinkClient(url) as c:
        assert await c.wait_connected(10), c.last_error
        rtt = []
        for _ in range(n):
            t0 = time.perf_counter()
            await c.request("status")
            rtt.append(1e3 * (time.perf_counter() - t0))
        idle = await loop_window(c, 3.0)
        idle_stops = await link_stops(c, n, running=False)
        run_stops = await link_stops(c, max(10, n // 10), running=True)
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


def link_bench(n: int) -> list[str]:
    with tempfile.TemporaryDirectory() as d:
        proc, url = start_controller(d)
        try:
            r = asyncio.run(link_bench_async(url, n))
        finally:
            proc.terminate()
            proc.wait(20)
    base = statistics.median(r["rtt"])
    out = [f"link only: controller loop priority {r['priority']}"]
    out.append(f"  link round trip of status   p50 {base:.3f} ms  p99 {pct(r['rtt'], 99):.3f} ms")
    for name, lat in (("stop, idle   ", r["idle_stops"]), ("stop, running", r["run_stops"])):
        p50, p99 = statistics.median(lat), pct(lat, 99)
        out.append(
            f"  {name} (n={len(lat):3d}): send -> applied cycle  p50 {p50:.3f} ms  "
            f"p99 {p99:.3f} ms  (x{p50 / base:.2f} / x{p99 / base:.2f} of the status p50)"
        )
    for name in ("idle", "calibrating", "running"):
        w = r[name]
        out.append(
            f"  loop {name:11s}: overrun fraction {w['overrun_fraction']:.4f}  rate "
            f"{w['rate_hz']:.0f} Hz  p99 cycle {w['p99_cycle_us']:.0f} us  "
            f"max {w['max_cycle_us']:.0f} us  ({w['state']})"
        )
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stops", type=int, default=300, help="stops per idle scenario")
    ap.add_argument("--running", type=int, default=30, help="stops per running scenario")
    ap.add_argument("--quick", action="store_true", help="60 idle and 10 running stops")
    ap.add_argument("--no-browser", action="store_true")
    ap.add_argument("--repo", type=Path, default=BENCH.parent, help="checkout to measure")
    ap.add_argument("--link", action="store_true", help="also the link alone")
    ap.add_argument(
        "--compare", action="store_true", help="first the old path (STOP_TRACE_OLD), same run"
    )
    args = ap.parse_args()
    n, n_run = (60, 10) if args.quick else (args.stops, args.running)
    for old in (True, False) if args.compare else (False,):
        for line in rest_bench(args.repo.resolve(), n, n_run, not args.no_browser, old):
            print(line, flush=True)
    if args.link:
        for line in link_bench(n):
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
