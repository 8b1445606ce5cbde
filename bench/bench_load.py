"""Load on the server while an assembly runs: 200 requests/s of mixed reads (GET /status,
/config, /runs, /gains) plus 10 websocket telemetry clients for 60 s, against `pipebolt serve`
on the simulator at speed 1; baseline: the same window without the load, in the same run.
A keeper polls /status once a second in every window and starts a new run whenever one ends,
so the assembly runs throughout.

Windows, per checkout: unloaded, loaded, loaded again. The second loaded window tells a
warm-up ramp (caches, the allocator's arenas, the first websocket clients: growth in the first
window only) from a leak (the same growth in every window).

Reports: the control loop's deadline misses (overruns / cycles) loaded vs unloaded
[percentage points], p50/p99 of GET /status under load (and of the keeper's polls unloaded),
the reads the generator got out, the server's CPU per read (its process CPU time over the
window / the reads answered, the websocket clients' share included; the 3D view's process
apart), RSS growth of the server, its 3D view's process and the controller process over each
window, and bytes per second per websocket client.
Targets: misses within 0.1 pp of unloaded; memory growth <= 10 MB over 60 s (judged on the
second loaded window when the first one is a ramp: both are printed).

    python bench/bench_load.py [--seconds 60] [--rate 200] [--clients 10] [--quick (10 s)]
        [--before DIR] [--rounds N] [--memtrace]

--before DIR: also serve that checkout (e.g. `git archive main` unpacked) side by side: both
run their assemblies all the time, and the load goes to one at a time, alternating the order
every round, so that both see the same machine; the ratios after / before are printed.
--memtrace: run the servers with PIPEBOLT_MEMTRACE=1 (server/memtrace.py) and print the
largest tracemalloc differences of each loaded window (from serve.log).
The load generator runs on the same machine (2 cores here): its own CPU counts in the figure.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import os
import re
import secrets
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx
import psutil
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # helpers.py

from helpers import REPO, SERVE, Served, children

READS = ("/status", "/config", "/runs", "/gains")
MB = 1024 * 1024
LINK_TIMEOUT_S = 30.0  # the heartbeat thread and the reads renew the lease; never trip here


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


def cpu_s(pid: int | None) -> float:
    """CPU time of `pid` so far [s], user + system (nan when gone)."""
    try:
        t = psutil.Process(pid).cpu_times()
    except (psutil.Error, TypeError, ValueError):
        return float("nan")
    return t.user + t.system


class Window:
    """One measurement window of one checkout: what the clients saw."""

    def __init__(self, name: str):
        self.name = name
        self.status_ms: list[float] = []
        self.requests = self.errors = self.skipped = 0
        self.ws_bytes: list[int] = []
        self.ws_lost: list[str] = []  # websocket clients whose connection broke


class Variant:
    """One `pipebolt serve` of checkout `repo`, and the keeper that keeps its assembly going."""

    def __init__(self, name: str, repo: Path, memtrace: bool) -> None:
        self.name, self.repo = name, repo
        template = SERVE
        if repo != REPO and "--link-timeout" in (repo / "pipebolt" / "link_options.py").read_text(
            errors="replace"
        ):  # helpers.Served passes it to this checkout only
            template += f" --link-timeout {LINK_TIMEOUT_S}"
        # a checkout without server/memtrace.py would die of SIGUSR1's default action
        self.can_trace = memtrace and (repo / "server" / "memtrace.py").exists()
        os.environ["PIPEBOLT_MEMTRACE"] = "1" if self.can_trace else "0"
        self.served = Served(Path(tempfile.mkdtemp(prefix="bench-load-")), secrets.token_hex(16),
                             template=template, timeout=180, cwd=repo)  # fmt: skip
        self.results: list[dict] = []
        self.windows: list[Window] = []
        self.polls = self.running_polls = self.starts = 0
        self.timed: Window | None = None  # the keeper's polls go into this window's figures

    async def keeper(self, client: httpx.AsyncClient, stop: asyncio.Event) -> None:
        """Once a second: /status (timed into self.timed); a new run when the last one ended."""
        api = self.served.api
        while not stop.is_set():
            t0 = time.perf_counter()
            with contextlib.suppress(httpx.HTTPError):
                r = await client.get(api + "/status")
                if self.timed is not None:
                    self.timed.status_ms.append(1e3 * (time.perf_counter() - t0))
                state = r.json().get("state") if r.status_code == 200 else None
                self.polls += 1
                self.running_polls += state in ("running", "calibrating")
                if state in ("idle", "stopped", "fault"):
                    await client.post(api + "/reset")
                    if (await client.post(api + "/start", json={})).status_code == 200:
                        self.starts += 1
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), 1.0)

    def memtrace(self) -> None:
        """Ask the server for a tracemalloc difference (server/memtrace.py, SIGUSR1)."""
        if not self.can_trace:
            return
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.served.proc.pid, signal.SIGUSR1)

    def close(self) -> None:
        self.served.close()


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


async def ws_client(url: str, w: Window, end: float) -> None:
    received = 0
    try:
        async with connect(url, max_size=None) as ws:
            while time.perf_counter() < end:
                try:
                    msg = await asyncio.wait_for(ws.recv(), max(0.01, end - time.perf_counter()))
                except TimeoutError:
                    break
                received += len(msg.encode() if isinstance(msg, str) else msg)
    except (OSError, ConnectionClosed) as exc:  # counted, and the window goes on
        w.ws_lost.append(f"{type(exc).__name__}: {exc}")
    w.ws_bytes.append(received)


async def loop_stats(client: httpx.AsyncClient, api: str) -> dict:
    """The loop's counters from GET /status; again after a transport error (an idle keep-alive
    connection the server closed, a server paused by a memtrace snapshot)."""
    for attempt in range(3):
        try:
            r = await client.get(api + "/status", timeout=60)
            r.raise_for_status()  # a 503: the link to the controller is reconnecting
            return r.json()["loop"]
        except httpx.HTTPError:
            if attempt == 2:
                raise
            await asyncio.sleep(2.0)
    raise AssertionError("unreachable")


async def window(v: Variant, client: httpx.AsyncClient, w: Window, seconds: float, rate: float,
                 clients: int) -> dict:  # fmt: skip
    """One window on v: the loop's counters, memory and CPU before and after."""
    served = v.served
    before = await loop_stats(client, served.api)
    view = children(served.proc.pid, b"server.view_host")  # the 3D view's process
    pids = served.proc.pid, served.controller_pid, view[0] if view else None
    mem0 = rss(pids[0]), rss(pids[1]), rss(pids[2])
    cpu0, view_cpu0 = cpu_s(pids[0]), cpu_s(pids[2])
    gen0 = cpu_s(os.getpid())
    v.timed = w
    t0 = time.perf_counter()
    end = t0 + seconds
    if rate > 0:
        ws = served.url.replace("http", "ws", 1) + f"/api/v1/telemetry?token={served.token}"
        await asyncio.gather(
            reads(client, served.api, rate, w, end),
            *[ws_client(ws, w, end) for _ in range(clients)],
        )
    await asyncio.sleep(max(0.0, end - time.perf_counter()))
    elapsed = time.perf_counter() - t0
    v.timed = None
    cpu1, view_cpu1 = cpu_s(pids[0]), cpu_s(pids[2])
    gen1 = cpu_s(os.getpid())
    after = await loop_stats(client, served.api)
    mem1 = rss(pids[0]), rss(pids[1]), rss(pids[2])
    cycles = after["cycles"] - before["cycles"]
    miss_pct = 100.0 * (after["overruns"] - before["overruns"]) / max(1, cycles)
    print(f"{v.name} {w.name}: window over after {elapsed:.1f} s: deadline misses "
          f"{miss_pct:.3f} %, {w.requests} reads, server RSS "
          f"{mem1[0] - mem0[0]:+.1f} MB, load average {os.getloadavg()[0]:.1f}",
          file=sys.stderr, flush=True)  # fmt: skip
    return {
        "cycles": cycles,
        "miss_pct": miss_pct,
        "rate_hz": cycles / elapsed,
        "server_mb": (mem0[0], mem1[0]),
        "controller_mb": (mem0[1], mem1[1]),
        "view_mb": (mem0[2], mem1[2]),
        "server_cpu_s": cpu1 - cpu0,
        "view_cpu_s": view_cpu1 - view_cpu0,
        "generator_cpu_s": gen1 - gen0,
        "elapsed": elapsed,
    }


async def run_all(variants: list[Variant], seconds: float, rate: float, clients: int,
                  rounds: int, memtrace: bool) -> None:  # fmt: skip
    """Every variant's keeper throughout; windows one variant at a time."""
    limits = httpx.Limits(max_connections=64, max_keepalive_connections=64)

    def client(v: Variant) -> httpx.AsyncClient:
        auth = {"Authorization": f"Bearer {v.served.token}"}
        return httpx.AsyncClient(headers=auth, timeout=10, limits=limits)

    http = [client(v) for v in variants]
    stop = asyncio.Event()
    keepers = [asyncio.create_task(v.keeper(c, stop)) for v, c in zip(variants, http, strict=True)]
    try:
        await asyncio.sleep(3.0)  # warm-up: the first runs started, the first answers given
        for k in range(rounds):
            order = list(zip(variants, http, strict=True))
            for v, c in order if k % 2 == 0 else order[::-1]:
                plan = (("unloaded", 0, 0), ("loaded", rate, clients), ("loaded 2", rate, clients))
                for name, r, n in plan:
                    if memtrace and r:
                        v.memtrace()  # the reference snapshot at the window's start
                    w = Window(name)
                    v.results.append(await window(v, c, w, seconds, r, n))
                    v.windows.append(w)
                    if memtrace and r:
                        v.memtrace()
    finally:
        stop.set()
        await asyncio.gather(*keepers, return_exceptions=True)
        for c in http:
            await c.aclose()


def merged(v: Variant, name: str) -> tuple[Window, dict]:
    """The windows called `name` of every round, pooled."""
    ws = [w for w in v.windows if w.name == name]
    rs = [r for w, r in zip(v.windows, v.results, strict=True) if w.name == name]
    w = Window(name)
    for x in ws:
        w.status_ms += x.status_ms
        w.ws_bytes += x.ws_bytes
        w.requests += x.requests
        w.errors += x.errors
        w.skipped += x.skipped
        w.ws_lost += x.ws_lost
    cycles = sum(r["cycles"] for r in rs)
    misses = sum(r["miss_pct"] * r["cycles"] / 100 for r in rs)
    elapsed = sum(r["elapsed"] for r in rs)
    growth = max(r["server_mb"][1] - r["server_mb"][0] for r in rs)
    cgrowth = max(r["controller_mb"][1] - r["controller_mb"][0] for r in rs)
    vgrowth = max(r["view_mb"][1] - r["view_mb"][0] for r in rs)
    return w, {
        "cycles": cycles,
        "miss_pct": 100.0 * misses / max(1, cycles),
        "rate_hz": cycles / elapsed,
        "server_mb": (rs[0]["server_mb"][0], rs[-1]["server_mb"][1]),
        "server_growth": growth,
        "controller_mb": (rs[0]["controller_mb"][0], rs[-1]["controller_mb"][1]),
        "controller_growth": cgrowth,
        "view_mb": (rs[0]["view_mb"][0], rs[-1]["view_mb"][1]),
        "view_growth": vgrowth,
        "server_cpu_s": sum(r["server_cpu_s"] for r in rs),
        "view_cpu_s": sum(r["view_cpu_s"] for r in rs),
        "generator_cpu_s": sum(r["generator_cpu_s"] for r in rs),
        "elapsed": elapsed,
    }


def report(name: str, w: Window, r: dict, clients: int) -> list[str]:
    s0, s1 = r["server_mb"]
    c0, c1 = r["controller_mb"]
    out = [f"{name}: {r['cycles']} cycles at {r['rate_hz']:.0f} Hz, deadline misses "
           f"{r['miss_pct']:.3f} %"]  # fmt: skip
    v0, v1 = r["view_mb"]
    out.append(f"  RSS server {s0:.1f} -> {s1:.1f} MB (largest growth in a window "
               f"{r['server_growth']:+.1f}), its 3D view's process {v0:.1f} -> {v1:.1f} MB "
               f"({r['view_growth']:+.1f}), controller {c0:.1f} -> {c1:.1f} MB "
               f"({r['controller_growth']:+.1f})")  # fmt: skip
    out.append(f"  server CPU {r['server_cpu_s'] / r['elapsed']:.2f} cores (its 3D view's "
               f"process {r['view_cpu_s'] / r['elapsed']:.2f}), load generator "
               f"{r['generator_cpu_s'] / r['elapsed']:.2f} cores")  # fmt: skip
    if w.status_ms:
        out.append(f"  GET /status p50 {statistics.median(w.status_ms):.1f} ms, p99 "
                   f"{pct(w.status_ms, 99):.1f} ms over {len(w.status_ms)} requests")  # fmt: skip
    if w.requests:
        out.append(f"  reads: {w.requests} in {r['elapsed']:.0f} s "
                   f"({w.requests / r['elapsed']:.0f}/s), {w.errors} not 200, {w.skipped} not "
                   f"sent (64 outstanding); server CPU per read (websockets included) "
                   f"{1e3 * r['server_cpu_s'] / w.requests:.2f} ms")  # fmt: skip
    if w.ws_bytes:
        per = [b / (r["elapsed"] / max(1, len(w.ws_bytes) // clients)) for b in w.ws_bytes]
        out.append(f"  websocket: {len(per)} client windows, median "
                   f"{statistics.median(per):.0f} B/s per client (min {min(per):.0f}, max "
                   f"{max(per):.0f})")  # fmt: skip
    if w.ws_lost:
        out.append(f"  websocket connections broken: {len(w.ws_lost)} ({w.ws_lost[0]})")
    return out


def memtrace_lines(v: Variant) -> list[str]:
    """The differences the server logged (server/memtrace.py)."""
    text = v.served.output()
    return [f"  {line}" for line in re.findall(r"^memtrace.*$", text, flags=re.M)]


def verdicts(v: Variant) -> tuple[dict, list[str]]:
    _, quiet = merged(v, "unloaded")
    _, first = merged(v, "loaded")
    _, second = merged(v, "loaded 2")
    delta = first["miss_pct"] - quiet["miss_pct"]
    delta2 = second["miss_pct"] - quiet["miss_pct"]
    g1 = max(first["server_growth"], first["controller_growth"], first["view_growth"])
    g2 = max(second["server_growth"], second["controller_growth"], second["view_growth"])
    out = [
        f"{v.name}: deadline misses loaded - unloaded: {delta:+.3f} pp, second loaded window "
        f"{delta2:+.3f} pp (target <= 0.1): {'met' if max(delta, delta2) <= 0.1 else 'MISSED'}",
        f"{v.name}: memory growth under load: first window {g1:+.1f} MB, second {g2:+.1f} MB "
        f"(target <= 10; a ramp if only the first grows): "
        f"{'met' if max(g1, g2) <= 10 else 'met in the second window' if g2 <= 10 else 'MISSED'}",
    ]
    return {"delta": delta, "delta2": delta2, "g1": g1, "g2": g2, "loaded": first}, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=200.0, help="reads per second")
    ap.add_argument("--clients", type=int, default=10, help="websocket telemetry clients")
    ap.add_argument("--quick", action="store_true", help="10 s windows")
    ap.add_argument("--before", type=Path, help="also serve this checkout, same run")
    ap.add_argument("--rounds", type=int, default=1, help="rounds of windows per checkout")
    ap.add_argument("--memtrace", action="store_true", help="tracemalloc in the servers")
    args = ap.parse_args()
    seconds = 10.0 if args.quick else args.seconds
    plan = [("before", args.before.resolve())] if args.before else []
    plan.append(("after" if args.before else "this", REPO))
    variants: list[Variant] = []
    try:
        for name, repo in plan:
            variants.append(Variant(name, repo, args.memtrace))
        print(f"serve up; windows of {seconds:g} s", file=sys.stderr, flush=True)
        asyncio.run(run_all(variants, seconds, args.rate, args.clients, args.rounds,
                            args.memtrace))  # fmt: skip
        lines = [f"load: {args.rate:.0f} reads/s + {args.clients} websocket clients, "
                 f"{seconds:.0f} s windows x {args.rounds} rounds, simulator at speed 1 under "
                 "pipebolt serve; load average (1, 5, 15 min) at the end "
                 f"{', '.join(f'{x:.1f}' for x in os.getloadavg())}"]  # fmt: skip
        figures = []
        for v in variants:
            lines.append(f"== {v.name} ({v.repo}): assembly running at "
                         f"{100 * v.running_polls / max(1, v.polls):.0f} % of the keeper's polls "
                         f"({v.starts} runs started)")  # fmt: skip
            for name in ("unloaded", "loaded", "loaded 2"):
                lines += report(name, *merged(v, name), args.clients)
            if args.memtrace:
                lines += memtrace_lines(v)
            f, out = verdicts(v)
            figures.append(f)
            lines += out
    finally:
        for v in variants:
            v.close()
    if len(variants) == 2:
        (a, b), (wa, wb) = (
            figures,
            (merged(variants[0], "loaded")[0], merged(variants[1], "loaded")[0]),
        )
        lines.append(
            f"after / before: miss delta {b['delta']:+.3f} / {a['delta']:+.3f} pp; reads out "
            f"x{wb.requests / max(1, wa.requests):.2f}; /status p50 "
            f"x{statistics.median(wb.status_ms) / statistics.median(wa.status_ms):.2f}, p99 "
            f"x{pct(wb.status_ms, 99) / pct(wa.status_ms, 99):.2f}; server CPU per read "
            f"x{(b['loaded']['server_cpu_s'] / max(1, wb.requests)) / (a['loaded']['server_cpu_s'] / max(1, wa.requests)):.2f}"
        )  # fmt: skip
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
