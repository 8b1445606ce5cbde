"""The operator console's targets, measured on a real `pipebolt serve` (two processes, loopback):

1. POST /api/v1/stop -> controller stopped: the HTTP round trip, and send -> the cycle that
   applied the stop (the controller reports that cycle's CLOCK_MONOTONIC time; client and
   controller read the same clock). Baseline in the same run: GET /api/v1/status round trip.
   [target p99 <= 20 ms]
2. Controller -> websocket client telemetry latency: client CLOCK_MONOTONIC at receipt minus
   the controller's CLOCK_MONOTONIC when it sampled the message. [target p50 <= 50 ms]
3. The 1 kHz loop's missed deadlines while running with the API server, the viser view and one
   headless Chromium on the dashboard (with the 3D view embedded) attached: the controller's
   own overrun counter (a cycle finishing after its deadline), over the window. [target <= 1 %]

Run: python bench/bench_console.py. Prints figures; asserts nothing. Needs /usr/bin/chromium
for part 3 (skipped, and said so, without it).
"""

from __future__ import annotations

import asyncio
import json
import shutil
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # helpers.py

from helpers import CHROMIUM, Served, launch_chromium

TOKEN = "bench-token-0123"


def http(method: str, url: str, body: dict | None = None) -> tuple[int, dict, float]:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method)
    req.add_header("Authorization", f"Bearer {TOKEN}")
    if data is not None:
        req.add_header("Content-Type", "application/json")
    t0 = time.monotonic()
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            payload = json.loads(r.read() or b"{}")
            code = r.status
    except urllib.error.HTTPError as e:
        code, payload = e.code, json.loads(e.read() or b"{}")
    return code, payload, t0


def pct(xs: list[float], q: float) -> float:
    v = sorted(xs)
    return v[min(len(v) - 1, round(q / 100 * (len(v) - 1)))]


async def telemetry_latency(ws_url: str, seconds: float) -> list[float]:
    import websockets

    out = []
    async with websockets.connect(ws_url) as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = json.loads(await ws.recv())
            now = time.monotonic()
            if msg.get("type") == "telemetry" and "mono" in msg:
                out.append(1e3 * (now - msg["mono"]))
    return out


def stop_latency(api: str, n: int) -> tuple[list[float], list[float], list[float]]:
    rtt, applied, base = [], [], []
    for _ in range(n):
        _, _, t0 = http("GET", f"{api}/status")
        base.append(1e3 * (time.monotonic() - t0))
        code, body, t0 = http("POST", f"{api}/stop")
        t1 = time.monotonic()
        rtt.append(1e3 * (t1 - t0))
        mono = (body.get("data") or {}).get("applied_monotonic")
        if code == 200 and mono is not None:
            applied.append(1e3 * (mono - t0))
        time.sleep(0.02)
    return rtt, applied, base


def loop_window(api: str, seconds: float) -> tuple[float, int, int]:
    _, s0, _ = http("GET", f"{api}/status")
    time.sleep(seconds)
    _, s1, _ = http("GET", f"{api}/status")
    cycles = s1["loop"]["cycles"] - s0["loop"]["cycles"]
    overruns = s1["loop"]["overruns"] - s0["loop"]["overruns"]
    return overruns / max(cycles, 1), cycles, overruns


def main() -> None:
    data = Path(tempfile.mkdtemp(prefix="pipebolt-bench-"))
    served = Served(data, TOKEN, timeout=90.0)
    api, api_port = served.api, served.api_port
    try:
        rtt, applied, base = stop_latency(api, 100)
        print(
            f"GET /status round trip (baseline): p50 {pct(base, 50):.2f} ms  p99 {pct(base, 99):.2f} ms"
        )
        print(
            f"POST /stop round trip, idle:       p50 {pct(rtt, 50):.2f} ms  p99 {pct(rtt, 99):.2f} ms "
            f"({pct(rtt, 50) / pct(base, 50):.2f} x baseline)"
        )
        if applied:
            print(
                f"POST /stop sent -> cycle applied:  p50 {pct(applied, 50):.2f} ms  p99 {pct(applied, 99):.2f} ms   [target p99 <= 20 ms]"
            )
        http("POST", f"{api}/reset")
        code, body, _ = http("POST", f"{api}/start")
        print(f"start: {code} {body.get('detail', '')}")
        time.sleep(3.0)
        ws = f"ws://127.0.0.1:{api_port}/api/v1/telemetry?rate_hz=30&token={TOKEN}"
        lat = asyncio.run(telemetry_latency(ws, 10.0))
        if lat:
            print(
                f"telemetry controller -> websocket client: n={len(lat)}  p50 {pct(lat, 50):.1f} ms  "
                f"p99 {pct(lat, 99):.1f} ms   [target p50 <= 50 ms]"
            )
        frac, cycles, over = loop_window(api, 10.0)
        print(
            f"loop while running, API only: {over} of {cycles} deadlines missed ({100 * frac:.3f} %)"
        )
        if Path(CHROMIUM).exists():
            from playwright.sync_api import sync_playwright

            with sync_playwright() as p:
                browser = launch_chromium(p)
                page = browser.new_page()
                # logged in as the dashboard is after its token was entered (reads need one)
                page.add_init_script(f"localStorage.setItem('pipebolt.token', '{TOKEN}')")
                # #view3d=on: the 3D view is drawn, also in software WebGL (else it starts paused)
                page.goto(f"http://127.0.0.1:{api_port}/#view3d=on")
                page.wait_for_timeout(3000)
                frac, cycles, over = loop_window(api, 15.0)
                browser.close()
            print(
                f"loop while running, API + viser + one Chromium on the dashboard (3D embedded): "
                f"{over} of {cycles} deadlines missed ({100 * frac:.3f} %)   [target <= 1 %]"
            )
        else:
            print(f"loop with a browser attached: skipped, {CHROMIUM} not found")
    finally:
        served.close()
        shutil.rmtree(data, ignore_errors=True)


if __name__ == "__main__":
    main()
