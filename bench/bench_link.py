"""Soak of the operator-link watchdog through the emulated wireless link (issue 9's target:
detected within link_timeout_s + 100 ms; no false trips over 10 minutes at 200 ms latency,
100 ms jitter and 5 % loss with the default timeout).

`pipebolt serve` (real time, default config: link_timeout_s = 1 s, on_link_loss = hold) behind
`pipebolt linkem`; one client does what the dashboard does (web/lease.js), through the proxy
only: the telemetry websocket with a heartbeat frame every 250 ms, and POST /heartbeat every
500 ms, at most two at once (each on a keep-alive connection of its own). Runs are started back
to back through the proxy. An outage of OUTAGE_S is injected every 20-40 s (linkem's control socket) while a run moves the
arm; after it the client resumes the paused run through the proxy.

Counted from the run records and the status (read directly from the server, not through the
proxy, without a token: renews nothing):
- false trips: link_lost events not explained by an injected outage (must be 0);
- detection of each injected outage: detected - last renewal that reached the controller
  (the target's measure, vs link_timeout_s) and detected - outage start (both
  CLOCK_MONOTONIC, the same clock in every process);
- each outage's controller state and phase at its start, and whether it hit a moving arm (the
  lease armed in every status poll from its start to link_timeout_s after it): the lease is
  armed only while a run moves the arm, so an outage during which the run ended or stopped
  moving is not due to be detected and is reported apart, not as undetected.

Run: python bench/bench_link.py [--minutes 10] [--quick (30 s)] [--rto-ms 200] [--seed 1].
Prints figures and ratios to link_timeout_s; asserts nothing.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # helpers.py

import httpx
from helpers import REPO, SERVE, Served
from websockets.asyncio.client import connect

from pipebolt.linkem import control

TOKEN = "bench-link-token-0123"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
TIMEOUT_S = 1.0  # the default link_timeout_s
OUTAGE_S = 2.0
WS_BEAT_S, HTTP_BEAT_S, HTTP_IN_FLIGHT = 0.25, 0.5, 2  # web/lease.js


def pct(xs: list[float], q: float) -> float:
    v = sorted(xs)
    return v[min(len(v) - 1, round(q / 100 * (len(v) - 1)))]


class Station:
    """The dashboard's renewals through the proxy, and the operator's commands."""

    def __init__(self, proxy: str):
        self.proxy = proxy
        self.http = httpx.AsyncClient(base_url=proxy + "/api/v1", timeout=60.0, headers=AUTH)
        self.beats = httpx.AsyncClient(base_url=proxy + "/api/v1", timeout=60.0, headers=AUTH)
        self.ws_frames = self.http_beats = self.ws_reconnects = 0

    async def ws_heartbeat(self) -> None:
        url = self.proxy.replace("http", "ws") + f"/api/v1/telemetry?rate_hz=10&token={TOKEN}"
        while True:
            try:
                async with connect(url, open_timeout=30, ping_interval=None) as ws:
                    reader = asyncio.create_task(self._drain(ws))
                    try:
                        while True:
                            await ws.send('{"type":"heartbeat"}')
                            self.ws_frames += 1
                            await asyncio.sleep(WS_BEAT_S)
                    finally:
                        reader.cancel()
            except (OSError, TimeoutError, Exception):
                self.ws_reconnects += 1
                await asyncio.sleep(0.5)

    @staticmethod
    async def _drain(ws) -> None:
        async for _ in ws:
            pass

    async def http_heartbeat(self) -> None:
        """As web/lease.js: one every HTTP_BEAT_S, at most HTTP_IN_FLIGHT at once (a second
        one goes out on another keep-alive connection while the first waits)."""
        gate = asyncio.Semaphore(HTTP_IN_FLIGHT)
        pending: set[asyncio.Task] = set()

        async def one() -> None:
            async with gate:
                try:
                    await self.beats.post("/heartbeat")
                    self.http_beats += 1
                except httpx.HTTPError:
                    pass

        while True:
            if not gate.locked():
                task = asyncio.create_task(one())
                pending.add(task)
                task.add_done_callback(pending.discard)
            await asyncio.sleep(HTTP_BEAT_S)

    async def command(self, name: str) -> int:
        try:
            return (await self.http.post(f"/{name}")).status_code
        except httpx.HTTPError:
            return 0


async def soak(served: Served, link_port: int, ctl: tuple[str, int], seconds: float, seed: int):
    direct = httpx.AsyncClient(base_url=served.api, timeout=10.0)  # no token: renews nothing
    station = Station(f"http://127.0.0.1:{link_port}")
    tasks = [asyncio.create_task(station.ws_heartbeat())]
    tasks.append(asyncio.create_task(station.http_heartbeat()))
    rng = random.Random(seed)
    outages: list[float] = []  # outage start times (CLOCK_MONOTONIC)
    run_ids: set[int] = set()
    end = time.monotonic() + seconds
    next_outage = time.monotonic() + (10.0 if seconds <= 60 else rng.uniform(20, 40))
    armed_s, last_poll = 0.0, time.monotonic()
    polls: list[tuple[float, str, str | None, bool]] = []  # (t, state, phase, lease armed)
    while time.monotonic() < end:
        try:
            st = (await direct.get("/status")).json()
        except httpx.HTTPError:
            st = {}
        now = time.monotonic()
        if "state" not in st:  # 503 (the controller link is down) or no answer: look again
            await asyncio.sleep(0.1)
            continue
        if st["state"] in ("calibrating", "running"):
            armed_s += now - last_poll
        last_poll = now
        armed = bool((st.get("lease") or {}).get("armed"))
        polls.append((now, st["state"], st.get("phase"), armed))
        if st.get("run_id") is not None:
            run_ids.add(st["run_id"])
        if st["state"] in ("idle", "stopped"):
            await station.command("start")
        elif st["state"] == "paused" and (not outages or now > outages[-1] + OUTAGE_S):
            await station.command("resume")
        elif st["state"] in ("calibrating", "running") and now >= next_outage:
            answer = await control(ctl, f"outage {OUTAGE_S}")
            outages.append(answer["t"])
            next_outage = now + OUTAGE_S + rng.uniform(20, 40)
        elif st["state"] == "fault":
            await station.command("reset")
        await asyncio.sleep(0.1)
    for t in tasks:
        t.cancel()
    stats = await control(ctl, "stats")
    await direct.post("/stop", headers=AUTH)  # end the last run so that its record is stored
    events = []
    for run_id in sorted(run_ids):
        for _ in range(100):
            run = (await direct.get(f"/runs/{run_id}")).json()
            if run.get("state") != "running":
                break
            await asyncio.sleep(0.2)
        events += list((run.get("summary") or {}).get("link_events", []))
    await direct.aclose()
    return station, outages, events, stats, armed_s, len(run_ids), polls


def outage_kinds(
    outages: list[float], injected: list[dict], polls: list[tuple[float, str, str | None, bool]]
) -> list[dict]:
    """Each outage: detected or not, and whether the arm moved (the lease armed) in every status
    poll from its start to link_timeout_s after it: the lease is armed only while a run moves
    the arm (docs/link-protocol.md), so only then is a loss due to be detected."""
    out = []
    for o in outages:
        seen = [p for p in polls if o <= p[0] <= o + TIMEOUT_S]
        first = seen[0] if seen else (o, "?", None, False)
        detected = any(o <= e["detected_monotonic"] <= o + OUTAGE_S + TIMEOUT_S + 1.0
                       for e in injected)  # fmt: skip
        out.append({
            "start": o, "detected": detected, "moving": bool(seen) and all(p[3] for p in seen),
            "state": first[1], "phase": first[2],
            "states": sorted({f"{p[1]}/{p[2]}" for p in seen}),
        })  # fmt: skip
    return out


def classify(outages: list[float], events: list[dict]) -> tuple[list[dict], list[dict]]:
    """(injected, false) link_lost events: injected when detected within an outage's window."""
    injected, false = [], []
    for e in events:
        if e["kind"] != "link_lost":
            continue
        t = e["detected_monotonic"]
        hit = any(o <= t <= o + OUTAGE_S + TIMEOUT_S + 1.0 for o in outages)
        (injected if hit else false).append(e)
    return injected, false


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--quick", action="store_true", help="30 s")
    p.add_argument("--latency-ms", type=float, default=200.0)
    p.add_argument("--jitter-ms", type=float, default=100.0)
    p.add_argument("--loss", type=float, default=0.05)
    p.add_argument("--rto-ms", type=float, default=200.0)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args()
    seconds = 30.0 if args.quick else args.minutes * 60.0
    with tempfile.TemporaryDirectory(prefix="bench-link-") as tmp:
        load0 = os.getloadavg()
        # --open-reads: the bench's own /status polls go without a token, so that they renew
        # nothing (any authenticated request renews the lease)
        served = Served(
            Path(tmp), TOKEN, template=SERVE + " --open-reads", heartbeat=False, timeout=300.0
        )
        cmd = [sys.executable, "-m", "pipebolt.linkem_cmd", "--listen", "127.0.0.1:0"]
        cmd += ["--target", f"127.0.0.1:{served.api_port}", "--control", "127.0.0.1:0"]
        cmd += ["--latency-ms", str(args.latency_ms), "--jitter-ms", str(args.jitter_ms)]
        cmd += ["--loss", str(args.loss), "--rto-ms", str(args.rto_ms), "--seed", str(args.seed)]
        proxy = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, text=True)
        try:
            ready = json.loads(proxy.stdout.readline())  # type: ignore[union-attr]
            ctl = ("127.0.0.1", ready["control_port"])
            result = asyncio.run(soak(served, ready["port"], ctl, seconds, args.seed))
        finally:
            proxy.terminate()
            proxy.wait(10)
            served.close()
    station, outages, events, stats, armed_s, runs, polls = result
    load = ", ".join(f"{a:.1f}/{b:.1f}" for a, b in zip(load0, os.getloadavg(), strict=True))
    print(f"machine: {os.cpu_count()} cores, load average (1, 5, 15 min) start/end: {load}")
    injected, false = classify(outages, events)
    print(
        f"link: {args.latency_ms:g} ms latency, +-{args.jitter_ms:g} ms jitter, "
        f"{100 * args.loss:g} % loss, RTO {args.rto_ms:g} ms (doubling); "
        f"link_timeout_s {TIMEOUT_S:g} s; soak {seconds:g} s, armed {armed_s:.0f} s, {runs} runs"
    )
    print(
        f"proxy: {stats['connections']} connections, {stats['chunks']} chunks, "
        f"{stats['losses']} lost transmissions, largest delay {stats['max_delay_s']:.3f} s; "
        f"client: {station.ws_frames} ws heartbeats, {station.http_beats} HTTP heartbeats, "
        f"{station.ws_reconnects} ws reconnects"
    )
    if not runs or armed_s < 0.5 * seconds:
        print(f"INVALID: the arm moved {armed_s:.0f} s of {seconds:g} s in {runs} runs: the soak "
              "measured too little (see the serve log)")  # fmt: skip
        return 1
    print(f"false trips: {len(false)}  (target 0)")
    for e in false:
        print(f"  false trip: phase {e['phase']}, age {e['age_s']:.3f} s")
    print(f"injected outages: {len(outages)} of {OUTAGE_S:g} s, detected {len(injected)}")
    kinds = outage_kinds(outages, injected, polls)
    moving = [k for k in kinds if k["moving"]]
    print(f"  {len(moving)} hit a moving arm (lease armed from the outage's start to "
          f"link_timeout_s after it): detected {sum(k['detected'] for k in moving)} of them "
          f"(target: all)")  # fmt: skip
    for k in kinds:
        if not k["detected"]:
            why = "MISSED while moving" if k["moving"] else "not due: the arm stopped moving"
            print(f"  outage at {k['state']}/{k['phase']} not detected ({why}); polls in its "
                  f"first {TIMEOUT_S:g} s: {', '.join(k['states']) or 'none'}")  # fmt: skip
    if injected:
        ages = [e["age_s"] for e in injected]
        since = []
        for e in injected:
            starts = [o for o in outages if o <= e["detected_monotonic"]]
            since.append(e["detected_monotonic"] - max(starts))
        print(
            f"detection after the last renewal: median {statistics.median(ages):.4f} s, "
            f"p99 {pct(ages, 99):.4f} s, max {max(ages):.4f} s; "
            f"ratio to link_timeout_s: median {statistics.median(ages) / TIMEOUT_S:.4f}, "
            f"max {max(ages) / TIMEOUT_S:.4f} (target <= {(TIMEOUT_S + 0.1) / TIMEOUT_S:.2f})"
        )
        print(
            f"detection after the outage began: median {statistics.median(since):.4f} s, "
            f"p99 {pct(since, 99):.4f} s, max {max(since):.4f} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
