"""Stop latency: from the REST request (POST /api/v1/stop) to the control cycle that applied it,
through a real `pipebolt serve` (web server + controller process, loopback), stage by stage.

Every process reads the same CLOCK_MONOTONIC: the bench stamps the request, the web server's
side is stamped by bench/stop_trace.py (the server runs under it: socket read, ASGI call, link
request, link frame written), the controller reports when its link read the frame
(`received_monotonic`), when the flag was set (`requested_monotonic`) and the cycle that applied
it (`applied_monotonic`). Scenarios, in the same run: no clients; the console with one headless
Chromium on the dashboard (3D view embedded: the telemetry websocket, viser, the viz thread).
Baseline measured in the same run: the round trip of GET /api/v1/status. The client keeps one
keep-alive connection per server, as a browser does (--fresh-connections: a new one per
request, as this bench did until session 7), and stamps when its request was written, so the
first stage splits into the client's own send and the wait for the server's read; the stops
read late are matched to the server's garbage collections and (STOP_TRACE_STALLS=1) its
event-loop stalls. With --browser-nice N the browser scenarios are measured again with the same Chromium at nice N: on this machine the
browser runs on the robot's own 2 cores with software WebGL, where a real remote station has
its own computer; the figures at normal priority are always printed first.

    python bench/bench_stop_latency.py [--stops 300] [--quick] [--before DIR] [--link]
        [--browser-nice 19] [--view3d on|auto]

Experiments (bench/stop_trace.py's switches reach the server through the environment):
STOP_TRACE_VIEW_IN_PROCESS=1 (the baseline: the 3D view inside the web server's process),
STOP_TRACE_NO_VIEW=1; STOP_BENCH_EXTRA_TAB=URL opens one more tab in the bench's Chromium.

--before DIR: also serve that checkout (e.g. `git archive main` unpacked) side by side, measured
in alternating blocks, so that both see the same machine load; the ratio after / before is
printed. --old-path: also this checkout with the server's path as it was (STOP_TRACE_OLD=1:
the FastAPI route, the default switch interval). --link: also the link alone (a LinkClient
straight to the controller process, no web server) and the loop's overrun fraction while idle,
calibrating and assembling. Prints figures; asserts nothing. Needs /usr/bin/chromium for the
browser.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import http.client
import json
import os
import random
import re
import shutil
import statistics
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # helpers.py

from helpers import CHROMIUM, SERVE, Served, launch_chromium, start_controller

from pipebolt.link import LinkClient
from pipebolt.pacing import raise_thread_nice

BENCH = Path(__file__).resolve().parent
TOKEN = "bench-stop-token-0123"
# (name, start key, end key): client c0, server stop_trace.py keys, controller reply keys
STAGES = [
    ("client -> server socket read", "c0", "rx"),
    ("  of it: client request() returned", "c0", "c_sent"),
    ("  of it: returned -> server read", "c_sent", "rx"),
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


_local = threading.local()
FRESH_CONNECTIONS = [False]  # --fresh-connections: a new TCP connection per request (urllib)


def _connection(url: str) -> tuple[http.client.HTTPConnection, str]:
    """This thread's keep-alive connection to url's server (a browser keeps its connection
    open too), and the path to ask for."""
    parts = urllib.parse.urlsplit(url)
    conns = _local.__dict__.setdefault("conns", {})
    conn = conns.get(parts.netloc)
    if conn is None:
        conn = conns[parts.netloc] = http.client.HTTPConnection(parts.netloc, timeout=10)
    return conn, parts.path


def post(url: str, method: str = "POST") -> tuple[int, dict, dict]:
    """(status, JSON body, stamps) of one request: c0 before it, c_sent once it is written to
    the socket (keep-alive connection only), c1 after the answer was read."""
    if FRESH_CONNECTIONS[0]:
        return _post_fresh(url, method)
    headers = {"Authorization": f"Bearer {TOKEN}", "Content-Length": "0"}
    for attempt in (0, 1):  # once more on a connection the server closed while idle
        conn, path = _connection(url)
        t: dict = {"c0": time.monotonic()}
        try:
            conn.request(method, path, body=b"" if method == "POST" else None, headers=headers)
            t["c_sent"] = time.monotonic()
            r = conn.getresponse()
            code, raw, trace = r.status, r.read(), r.headers["x-stop-trace"]
            break
        except (http.client.HTTPException, OSError):
            conn.close()
            if attempt:
                raise
    t["c1"] = time.monotonic()
    return code, *_stamped(t, json.loads(raw or b"{}"), trace)


def _post_fresh(url: str, method: str) -> tuple[int, dict, dict]:
    req = urllib.request.Request(url, data=b"" if method == "POST" else None, method=method)
    req.add_header("Authorization", f"Bearer {TOKEN}")
    t: dict = {"c0": time.monotonic()}
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            code, body, trace = r.status, json.loads(r.read() or b"{}"), r.headers["x-stop-trace"]
    except urllib.error.HTTPError as e:
        code, body, trace = e.code, json.loads(e.read() or b"{}"), None
    t["c1"] = time.monotonic()
    return code, *_stamped(t, body, trace)


def _stamped(t: dict, body: dict, trace: str | None) -> tuple[dict, dict]:
    t.update(json.loads(trace) if trace else {})
    data = body.get("data") if isinstance(body, dict) else None
    for key in ("received_monotonic", "requested_monotonic", "applied_monotonic"):
        if isinstance(data, dict) and isinstance(data.get(key), float):
            t[key] = data[key]
    return body, t


def stops(api: str, n: int, rng: random.Random, running: bool = False) -> dict:
    """`_stops` on a thread at the raised priority of the stop path (the client stands for the
    operator's station, not for the robot computer's load; Chromium stays at normal)."""
    with ThreadPoolExecutor(1, initializer=raise_thread_nice) as pool:
        return pool.submit(_stops, api, n, rng, running).result()


def _stops(api: str, n: int, rng: random.Random, running: bool = False) -> dict:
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


class Variant:
    """One `pipebolt serve` under bench/stop_trace.py: from checkout `repo`; old: the server's
    path as before server/fast_stop.py (STOP_TRACE_OLD)."""

    def __init__(self, name: str, repo: Path, old: bool = False) -> None:
        self.name, self.repo = name, repo
        self.data = Path(tempfile.mkdtemp(prefix="pipebolt-stopbench-"))
        template = SERVE.replace("-m pipebolt.cli", str(BENCH / "stop_trace.py"))
        os.environ["STOP_TRACE_OLD"] = "1" if old else "0"
        for attempt in range(3):  # a loaded machine may start the controller too slowly
            try:
                self.served = Served(self.data, TOKEN, template=template, timeout=180, cwd=repo)
                break
            except RuntimeError as exc:
                if attempt == 2:
                    raise
                print(f"  {name}: serve failed to start, again: {str(exc)[-200:]}", file=sys.stderr)
        self.results: dict[str, dict] = {}
        post(f"{self.served.api}/stop")  # warm up: the first stop

    def add(self, scenario: str, r: dict) -> None:
        acc = self.results.setdefault(scenario, {"traces": [], "status_ms": []})
        for k in acc:
            acc[k] += r[k]

    def close(self) -> None:
        self.served.close()
        shutil.rmtree(self.data, ignore_errors=True)


def renice_tree(root: int, nice: int) -> int:
    """Every thread of every descendant process of `root` whose name has "chrom" to nice `nice`
    (Linux: nice is per thread; the threads and processes they start inherit it). Returns how
    many threads it reached."""
    import psutil

    n = 0
    for proc in psutil.Process(root).children(recursive=True):
        try:
            if "chrom" not in proc.name():
                continue
            for t in proc.threads():
                os.setpriority(os.PRIO_PROCESS, t.id, nice)
                n += 1
        except (psutil.Error, ProcessLookupError, PermissionError):
            continue
    return n


def rest_bench(variants: list[tuple[str, Path, bool]], n: int, n_running: int, block: int,
               browser: bool, browser_nice: int | None = None,
               view3d: str = "on") -> None:  # fmt: skip
    """All variants served side by side (the same machine load for each), measured in
    alternating blocks of `block` stops; with the browser, one Chromium has a tab on each
    variant's dashboard (3D view embedded): each server has one browser attached, and the
    machine carries one tab per variant."""
    rng = random.Random(9)
    scenarios = [("no clients, idle", False, False)]
    if n_running:
        scenarios.append(("no clients, running", False, True))
    if browser and Path(CHROMIUM).exists():
        scenarios.append(("console + one Chromium, idle", True, False))
        if n_running:
            scenarios.append(("console + one Chromium, running", True, True))
        if browser_nice is not None:  # the same browser, reniced: the remote station's stand-in
            niced = f"console + one Chromium at nice {browser_nice} (remote station's stand-in)"
            scenarios.append((f"{niced}, idle", True, False))
            if n_running:
                scenarios.append((f"{niced}, running", True, True))
    served: list[Variant] = []
    try:
        for name, repo, old in variants:
            served.append(Variant(name, repo, old))
        pw = chromium = None
        for scenario, with_browser, running in scenarios:
            if with_browser and chromium is None:  # one tab on each variant's dashboard
                from playwright.sync_api import sync_playwright

                pw = sync_playwright().start()
                chromium = launch_chromium(pw)
                for v in served:
                    page = chromium.new_page()
                    # logged in, as the dashboard is after its token was entered: without it
                    # (reads need a token since the roles) the page had no telemetry and no
                    # 3D view, and this scenario measured an idle tab
                    page.add_init_script(f"localStorage.setItem('pipebolt.token', '{TOKEN}')")
                    # #view3d=on (the default here): the 3D view drawn, also in software WebGL
                    # (else it starts paused there, web/view.js): the worst case, as the
                    # figures always were; --view3d auto: the dashboard as a user gets it
                    page.goto(f"{v.served.url}/#view3d={view3d}", wait_until="commit",
                              timeout=120e3)  # fmt: skip
                if extra := os.environ.get("STOP_BENCH_EXTRA_TAB"):  # experiment: one more tab
                    chromium.new_page().goto(extra, wait_until="commit", timeout=120e3)
                page.wait_for_timeout(8000)  # telemetry websockets and 3D views up
                for tab in [pg for ctx in chromium.contexts for pg in ctx.pages]:
                    shown = tab.evaluate(
                        "[document.getElementById('whoami')?.textContent,"
                        " document.getElementById('viser')?.getAttribute('src')]"
                    )
                    print(f"  dashboard {tab.url}: logged in as {shown[0]!r}, 3D view "
                          f"{shown[1]!r} (#view3d={view3d})")  # fmt: skip
            if with_browser and "at nice" in scenario and browser_nice is not None:
                threads = renice_tree(os.getpid(), browser_nice)
                print(f"  Chromium: {threads} threads at nice {browser_nice}", file=sys.stderr)
            total = n_running if running else n
            size = max(1, block // 5) if running else block
            for _ in range(max(1, round(total / size))):
                for v in served:
                    v.add(scenario, stops(v.served.api, size, rng, running))
            for line in report(scenario, served):  # as it comes: a later scenario may fail
                print(line, flush=True)
        if chromium is not None:
            chromium.close()
            pw.stop()
    finally:
        for v in served:
            v.close()


LATE_READ_S = 5e-3  # a stop whose read came this long after it was sent: looked into


def late_reads(r: dict) -> list[dict]:
    """The scenario's stops that the server read more than LATE_READ_S after they were sent."""
    sent = [t for t in r["traces"] if "c_sent" in t and "rx" in t]
    return [t for t in sent if t["rx"] - t["c_sent"] > LATE_READ_S]


def gc_pauses(log: str) -> list[tuple[float, float, str]]:
    """(start, end, thread) CLOCK_MONOTONIC of the server's garbage collections longer than
    2 ms, from its log (bench/stop_trace.py)."""
    found = re.findall(r"^gc pause ([\d.]+) ms gen \d at ([\d.]+)(?: in (.*))?$", log, re.M)
    return [(float(at) - float(ms) / 1e3, float(at), who or "?") for ms, at, who in found]


def gc_lines(r: dict, pauses: list[tuple[float, float, str]]) -> list[str]:
    """How many of the scenario's stops were read late, and how many of those overlapped a
    garbage collection of the server."""
    traces = [t for t in r["traces"] if "c_sent" in t and "rx" in t]
    if not traces:
        return []
    t0, t1 = min(t["c0"] for t in traces), max(t["c1"] for t in traces)
    during = [(a, b, who) for a, b, who in pauses if b >= t0 and a <= t1]
    slow = late_reads(r)
    hit = [t for t in slow if any(a <= t["rx"] and b >= t["c_sent"] for a, b, _ in during)]
    longest = max((1e3 * (b - a) for a, b, _ in during), default=0.0)
    threads = collections.Counter(who for _, _, who in during)
    return [f"  server gc pauses > 2 ms during it: {len(during)} (longest {longest:.1f} ms; "
            f"by thread {dict(threads.most_common(4))}); stops read > {LATE_READ_S * 1e3:g} ms "
            f"after they were sent: {len(slow)}, of them during a gc pause: {len(hit)}"]  # fmt: skip


def worker_lines(r: dict, log: str) -> list[str]:
    """The server's thread-pool jobs longer than 5 ms (bench/stop_trace.py) during which a
    late-read stop of this scenario waited for the server's read."""
    jobs = re.findall(
        r"^worker job ([\d.]+) ms cpu ([\d.]+) ms queued ([\d.]+) ms (\S+) at ([\d.]+)$", log, re.M
    )
    spans = [(float(at) - float(ms) / 1e3, float(at), float(ms), f"cpu {cpu}, queued {q}", name)
             for ms, cpu, q, name, at in jobs]  # fmt: skip
    slow = late_reads(r)
    out = [f"  thread-pool jobs > 5 ms in the whole run: {len(spans)}"]
    for name in sorted({j[3] for j in jobs}):
        mine = [j for j in jobs if j[3] == name]
        wall, cpu, queued = ([float(j[k]) for j in mine] for k in (0, 1, 2))
        out.append(f"    {name}: {len(mine)}, median wall {statistics.median(wall):.1f} ms, "
                   f"on a CPU {statistics.median(cpu):.1f}, queued {statistics.median(queued):.1f}, "
                   f"max wall {max(wall):.0f}")  # fmt: skip
    for t in slow:
        near = [j for j in spans if j[0] <= t["rx"] and j[1] >= t["c_sent"]]
        text = "; ".join(f"{n} {ms:.0f} ms ({c})" for _, _, ms, c, n in near) or "none"
        out.append(
            f"  stop read {1e3 * (t['rx'] - t['c_sent']):.0f} ms late: overlapping jobs: {text}"
        )
    return out


def stall_lines(r: dict, log: str) -> list[str]:
    """The server's event-loop stalls (STOP_TRACE_STALLS=1, bench/stop_trace.py) that ended
    while a late-read stop of this scenario waited for the server's read."""
    stalls = re.findall(r"^loop stall (\d+) ms at ([\d.]+): (.*)$", log, re.M)
    out = []
    for t in late_reads(r):
        for ms, at, where in stalls:
            if t["c_sent"] - 0.01 <= float(at) <= t["rx"] + 0.05:
                out.append(f"  stall {ms} ms near a stop read {1e3 * (t['rx'] - t['c_sent']):.0f}"
                           f" ms late: {where[:1500]}")  # fmt: skip
    return out


def report(scenario: str, served: list[Variant]) -> list[str]:
    out: list[str] = []
    for v in served:
        out += stage_table(f"{scenario} -- {v.name} ({v.repo})", v.results[scenario])
        log = v.served.output()
        out += gc_lines(v.results[scenario], gc_pauses(log))
        out += worker_lines(v.results[scenario], log)
        out += stall_lines(v.results[scenario], log)
    if len(served) > 1:
        first, last = served[0].results[scenario], served[-1].results[scenario]
        a = [1e3 * (t["applied_monotonic"] - t["c0"]) for t in first["traces"]]
        b = [1e3 * (t["applied_monotonic"] - t["c0"]) for t in last["traces"]]
        out.append(
            f"  {served[-1].name} / {served[0].name}: total p50 x{statistics.median(b) / statistics.median(a):.2f}, "
            f"p99 x{pct(b, 99) / pct(a, 99):.2f}"
        )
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
        "--before", type=Path, help="also serve this checkout (e.g. an export of main), same run"
    )
    ap.add_argument(
        "--old-path", action="store_true", help="also this checkout with STOP_TRACE_OLD=1"
    )
    ap.add_argument("--block", type=int, default=50, help="stops per alternating block")
    ap.add_argument(
        "--browser-nice",
        type=int,
        default=None,
        metavar="N",
        help="also the browser scenarios with Chromium at nice N (19: it stands for the remote "
        "station, which is not the robot's computer; the figures at normal priority come first)",
    )
    ap.add_argument(
        "--fresh-connections",
        action="store_true",
        help="a new TCP connection per request (urllib), as this bench did until session 7; "
        "default: one keep-alive connection per server, as a browser keeps",
    )
    ap.add_argument(
        "--view3d",
        choices=("on", "auto"),
        default="on",
        help="the dashboard's #view3d: on (default) draws the embedded 3D view even in software "
        "WebGL, the worst case; auto is what a user gets: paused on a software renderer",
    )
    args = ap.parse_args()
    FRESH_CONNECTIONS[0] = args.fresh_connections
    n, n_run = (60, 10) if args.quick else (args.stops, args.running)
    variants = [("before", args.before.resolve(), False)] if args.before else []
    if args.old_path:
        variants.append(("old path", args.repo.resolve(), True))
    variants.append(("after", args.repo.resolve(), False))
    block = min(args.block, n)
    rest_bench(variants, n, n_run, block, not args.no_browser, args.browser_nice, args.view3d)
    if args.link:
        for line in link_bench(n):
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
