"""Load on the server while an assembly runs: 200 requests/s of mixed reads (GET /status,
/config, /runs, /gains) plus 10 websocket telemetry clients for 60 s, against `pipebolt serve`
on the simulator at speed 1; baseline: the same window without the load, in the same run.
A keeper polls /status once a second in both windows and starts a new run whenever one ends.

Reports: the control loop's deadline misses (overruns / cycles) loaded vs unloaded
[percentage points], p50/p99 of GET /status under load (and of the keeper's polls unloaded),
RSS growth of the server and the controller process over each window, and bytes per second per
websocket client. Targets: misses within 0.1 pp of unloaded; memory growth <= 10 MB.

Run: python bench/bench_load.py [--seconds 60] [--rate 200] [--clients 10] [--quick (10 s)].
The load generator runs on the same machine (2 cores here): its own CPU counts in the figure.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import secrets
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx
import psutil
from websockets.asyncio.client import connect

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # helpers.py

from helpers import Served

READS = ("/status", "/config", "/runs", "/gains")
MB = 1024 * 1024


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    v = sorted(values)
    return v[min(len(v) - 1, round(q / 100 * (len(v) - 1)))]


def rss(pid: int | None) -> float:
    """Resident memory of `pid` [MB] (nan when gone)."""
    try:
        return psutil.Process(pid).memory_info().rss / MB
    except (psutil.Error, TypeError, ValueError):
        return float("nan")


class Window:
    """One measurement window: loop statistics and memory before and after."""

    def __init__(self, name: str):
        self.name = name
        self.status_ms: list[float] = []
        self.requests = self.errors = self.skipped = 0
        self.ws_bytes: list[int] = []
        self.starts = 0
        self.running_polls = self.polls = 0


async def keeper(client: httpx.AsyncClient, api: str, w: Window, stop: asyncio.Event) -> None:
    """Once a second: /status (timed); a new run when the last one ended."""
    while not stop.is_set():
        t0 = time.perf_counter()
        r = await client.get(api + "/status")
        if w.name == "unloaded":
            w.status_ms.append(1e3 * (time.perf_counter() - t0))
        state = r.json().get("state") if r.status_code == 200 else None
        w.polls += 1
        w.running_polls += state in ("running", "calibrating")
        if state in ("idle", "stopped", "fault"):
            await client.post(api + "/reset")
            if (await client.post(api + "/start", json={})).status_code == 200:
                w.starts += 1
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), 1.0)


async def reads(client: httpx.AsyncClient, api: str, rate: float, w: Window, end: float) -> None:
    """`rate` requests/s on an absolute schedule, round robin over READS, at most 64 open."""
    period, gate = 1.0 / rate, asyncio.Semaphore(64)
    tasks: set[asyncio.Task] = set()

    async def one(path: str) -> None:
        async with gate:
            t0 = time.perf_counter()
            try:
                r = await client.get(api + path)
                ok = r.status_code == 200
            except httpx.HTTPError:
                ok = False
            if path == "/status" and ok:
                w.status_ms.append(1e3 * (time.perf_counter() - t0))
            w.requests += 1
            w.errors += not ok

    due = time.perf_counter()
    for path in itertools.cycle(READS):
        if due >= end or time.perf_counter() >= end:
            break
        await asyncio.sleep(max(0.0, due - time.perf_counter()))
        due += period
        if gate.locked():  # 64 answers outstanding: the server is behind; no client backlog
            w.skipped += 1
            continue
        task = asyncio.create_task(one(path))
        tasks.add(task)
        task.add_done_callback(tasks.discard)
    if tasks:
        _, late = await asyncio.wait(tasks, timeout=5.0)
        for task in late:
            task.cancel()


async def ws_client(url: str, w: Window, i: int, end: float) -> None:
    received = 0
    async with connect(url, max_size=None) as ws:
        while time.perf_counter() < end:
            try:
                msg = await asyncio.wait_for(ws.recv(), max(0.01, end - time.perf_counter()))
            except TimeoutError:
                break
            received += len(msg.encode() if isinstance(msg, str) else msg)
    w.ws_bytes.append(received)


async def window(served: Served, w: Window, seconds: float, rate: float, clients: int) -> dict:
    headers = {"Authorization": f"Bearer {served.token}"}
    limits = httpx.Limits(max_connections=64, max_keepalive_connections=64)
    async with httpx.AsyncClient(headers=headers, timeout=10, limits=limits) as client:
        before = (await client.get(served.api + "/status")).json()["loop"]
        mem0 = rss(served.proc.pid), rss(served.controller_pid)
        stop = asyncio.Event()
        keep = asyncio.create_task(keeper(client, served.api, w, stop))
        t0 = time.perf_counter()
        end = t0 + seconds
        load = []
        if rate > 0:
            load.append(reads(client, served.api, rate, w, end))
            ws = served.url.replace("http", "ws", 1) + "/api/v1/telemetry"
            ws += f"?token={served.token}"
            load += [ws_client(ws, w, i, end) for i in range(clients)]
            await asyncio.gather(*load)
        await asyncio.sleep(max(0.0, end - time.perf_counter()))
        elapsed = time.perf_counter() - t0
        print(f"{w.name}: window over after {elapsed:.1f} s", file=sys.stderr, flush=True)
        stop.set()
        await keep
        after = (await client.get(served.api + "/status")).json()["loop"]
        mem1 = rss(served.proc.pid), rss(served.controller_pid)
    cycles = after["cycles"] - before["cycles"]
    overruns = after["overruns"] - before["overruns"]
    return {
        "cycles": cycles,
        "miss_pct": 100.0 * overruns / max(1, cycles),
        "rate_hz": cycles / elapsed,
        "server_mb": (mem0[0], mem1[0]),
        "controller_mb": (mem0[1], mem1[1]),
        "elapsed": elapsed,
    }


def report(name: str, w: Window, r: dict, clients: int) -> None:
    s0, s1 = r["server_mb"]
    c0, c1 = r["controller_mb"]
    print(f"{name}: {r['cycles']} cycles at {r['rate_hz']:.0f} Hz, deadline misses "
          f"{r['miss_pct']:.3f} %; assembly running at {100 * w.running_polls / max(1, w.polls):.0f} "
          f"% of the keeper's polls ({w.starts} runs started)")  # fmt: skip
    print(f"  RSS server {s0:.1f} -> {s1:.1f} MB ({s1 - s0:+.1f}), controller {c0:.1f} -> "
          f"{c1:.1f} MB ({c1 - c0:+.1f})")  # fmt: skip
    if w.status_ms:
        print(f"  GET /status p50 {statistics.median(w.status_ms):.1f} ms, p99 "
              f"{pct(w.status_ms, 99):.1f} ms over {len(w.status_ms)} requests")  # fmt: skip
    if w.requests:
        print(f"  reads: {w.requests} in {r['elapsed']:.0f} s ({w.requests / r['elapsed']:.0f}/s), "
              f"{w.errors} not 200, {w.skipped} not sent (64 outstanding)")  # fmt: skip
    if w.ws_bytes:
        per = [b / r["elapsed"] for b in w.ws_bytes]
        print(f"  websocket: {len(per)}/{clients} clients, median {statistics.median(per):.0f} "
              f"B/s per client (min {min(per):.0f}, max {max(per):.0f})")  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=200.0, help="reads per second")
    ap.add_argument("--clients", type=int, default=10, help="websocket telemetry clients")
    ap.add_argument("--quick", action="store_true", help="10 s windows")
    args = ap.parse_args()
    seconds = 10.0 if args.quick else args.seconds
    served = Served(Path(tempfile.mkdtemp(prefix="bench-load-")), secrets.token_hex(16),
                    timeout=180)  # fmt: skip
    try:
        quiet, loaded = Window("unloaded"), Window("loaded")
        # warm-up: the first run started, the server's first answers given
        print(f"serve up; windows of {seconds:g} s", file=sys.stderr, flush=True)
        asyncio.run(window(served, Window("warm-up"), 3.0, 0, 0))
        r0 = asyncio.run(window(served, quiet, seconds, 0, 0))
        r1 = asyncio.run(window(served, loaded, seconds, args.rate, args.clients))
    finally:
        served.close()
    print(f"load: {args.rate:.0f} reads/s + {args.clients} websocket clients, {seconds:.0f} s "
          "windows, simulator at speed 1 under pipebolt serve")  # fmt: skip
    report("unloaded", quiet, r0, args.clients)
    report("loaded", loaded, r1, args.clients)
    delta = r1["miss_pct"] - r0["miss_pct"]
    growth = max(r1["server_mb"][1] - r1["server_mb"][0],
                 r1["controller_mb"][1] - r1["controller_mb"][0])  # fmt: skip
    print(f"deadline misses loaded - unloaded: {delta:+.3f} pp (target <= 0.1): "
          f"{'met' if delta <= 0.1 else 'MISSED'}")  # fmt: skip
    print(f"memory growth under load: {growth:+.1f} MB (target <= 10): "
          f"{'met' if growth <= 10 else 'MISSED'}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
