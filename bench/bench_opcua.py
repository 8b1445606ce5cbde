"""OPC UA stop latency: from an OPC UA client's Stop call to the control cycle that applied it,
through a real `pipebolt serve --opcua` (web server + controller process, loopback), against
the REST stop (POST /api/v1/stop) measured in the same run, alternating, under the same load.

The client stamps CLOCK_MONOTONIC before the call; the controller's reply (the Stop method's
Reply output, the REST answer's data) carries `received_monotonic` (its link read the frame)
and `applied_monotonic` (the cycle that applied it); the same clock in every process. The OPC UA
client is what a SCADA would be: Basic256Sha256 SignAndEncrypt, logged in with a token, with a
subscription on every variable of the address space (100 ms publishing interval).
Scenarios: idle (the arm still), and running (each stop 0.1-0.3 s into a fresh run: reset, start
over REST). Target: OPC UA stop p99 <= 20 ms. Prints figures; asserts nothing.

    python bench/bench_opcua.py [--stops 300] [--running 30] [--quick]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import shutil
import statistics
import sys
import tempfile
import time
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # helpers.py

from asyncua import Client, ua
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256
from helpers import SERVE, Served

from pipebolt.pacing import raise_thread_nice
from pipebolt.serve_cmd import free_port
from server.opcua import model

TOKEN = "bench-opcua-token-0123"
TARGET_P99_MS = 20.0


def pct(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, round(q / 100 * (len(v) - 1)))]


def rest(api: str, path: str) -> tuple[dict, float]:
    """(answer's data, client stamp before the request) of POST {api}/{path}."""
    req = urllib.request.Request(f"{api}/{path}", data=b"", method="POST")
    req.add_header("Authorization", f"Bearer {TOKEN}")
    t0 = time.monotonic()
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            body = json.loads(r.read() or b"{}")
    except urllib.error.HTTPError as e:  # a reset or start refused: the scenario goes on
        body = {"detail": e.read().decode(errors="replace")}
    return body.get("data") or {}, t0


class OpcUaStops:
    def __init__(self, url: str, pki: Path) -> None:
        self.url, self.pki = url, pki

    async def __aenter__(self) -> OpcUaStops:
        c = self.client = Client(self.url, timeout=10)
        c.application_uri = "urn:pipebolt:bench-client"
        cert, key = await c.setup_self_signed_certificate(
            self.pki / "key.pem", self.pki / "cert.der"
        )
        await c.set_security(
            SecurityPolicyBasic256Sha256,
            str(cert),
            str(key),
            mode=ua.MessageSecurityMode.SignAndEncrypt,
        )
        c.set_user("engineer")
        c.set_password(TOKEN)
        await c.connect()
        ns = await c.get_namespace_index(model.NAMESPACE_URI)
        self.root = c.get_node(ua.NodeId(model.ROOT, ns))
        # the method's NodeId, resolved once (as a SCADA tag is): a browse name would cost a
        # TranslateBrowsePathsToNodeIds round trip before every call
        self.stop_id = (await self.root.get_child(f"{ns}:Stop")).nodeid
        self.sub = await c.create_subscription(100, _Ignore())
        nodes = [
            c.get_node(ua.NodeId(f"{model.ROOT}.{v.path.replace('/', '.')}", ns))
            for v in model.VARIABLES
        ]
        await self.sub.subscribe_data_change(nodes)
        return self

    async def __aexit__(self, *exc) -> None:
        await self.sub.delete()
        await self.client.disconnect()

    async def stop(self) -> tuple[dict, float]:
        t0 = time.monotonic()
        _, _, reply = await self.root.call_method(self.stop_id)
        return json.loads(reply), t0


class _Ignore:
    def datachange_notification(self, node, val, data) -> None:
        pass


def sample(data: dict, t0: float) -> dict | None:
    if not data.get("applied") or "applied_monotonic" not in data:
        return None
    return {
        "total": 1e3 * (data["applied_monotonic"] - t0),
        "to_controller": 1e3 * (data["received_monotonic"] - t0),
        "to_method": 1e3 * (data["opcua_call_monotonic"] - t0)
        if "opcua_call_monotonic" in data
        else None,
        "in_controller": 1e3 * (data["applied_monotonic"] - data["received_monotonic"]),
    }


async def scenario(
    ua_stops: OpcUaStops, api: str, n: int, running: bool, rng: random.Random
) -> dict:
    out: dict[str, list[dict]] = {"opcua": [], "rest": []}
    loop = asyncio.get_running_loop()
    for i in range(n):
        order = ("opcua", "rest") if i % 2 == 0 else ("rest", "opcua")
        for path in order:
            if running:
                await loop.run_in_executor(None, rest, api, "reset")
                await loop.run_in_executor(None, rest, api, "start")
                await asyncio.sleep(rng.uniform(0.1, 0.3))
            else:
                await asyncio.sleep(rng.uniform(0.005, 0.03))
            if path == "opcua":
                data, t0 = await ua_stops.stop()
            else:  # urllib blocks this loop for the request, as a REST client would its own
                data, t0 = rest(api, "stop")
            s = sample(data, t0)
            if s is None:
                print(f"  {path} stop not applied: {data}", file=sys.stderr)
            else:
                out[path].append(s)
    return out


def table(name: str, r: dict) -> list[str]:
    lines = [f"{name}:"]
    for path in ("opcua", "rest"):
        v = r[path]
        if not v:
            lines.append(f"  {path:5s}: no stop applied")
            continue
        tot = [s["total"] for s in v]
        to_c = [s["to_controller"] for s in v]
        in_c = [s["in_controller"] for s in v]
        to_m = [s["to_method"] for s in v if s.get("to_method") is not None]
        method = (
            f" | to the method p50 {statistics.median(to_m):.3f} p99 {pct(to_m, 99):.3f}"
            if to_m
            else ""
        )
        lines.append(
            f"  {path:5s} (n={len(v):3d}) call -> applied cycle p50 {statistics.median(tot):7.3f} ms  "
            f"p99 {pct(tot, 99):7.3f} ms  max {max(tot):7.3f} ms | to controller p50 "
            f"{statistics.median(to_c):.3f} p99 {pct(to_c, 99):.3f} | in controller p50 "
            f"{statistics.median(in_c):.3f} p99 {pct(in_c, 99):.3f}{method}"
        )
    if r["opcua"] and r["rest"]:
        a = [s["total"] for s in r["opcua"]]
        b = [s["total"] for s in r["rest"]]
        p99 = pct(a, 99)
        lines.append(
            f"  opcua / rest: p50 x{statistics.median(a) / statistics.median(b):.2f}, p99 "
            f"x{p99 / pct(b, 99):.2f}; OPC UA p99 {p99:.2f} ms vs target <= {TARGET_P99_MS:g} ms: "
            f"{'met' if p99 <= TARGET_P99_MS else 'NOT met'}"
        )
    return lines


async def bench(url: str, api: str, pki: Path, n: int, n_running: int) -> list[str]:
    rng = random.Random(10)
    async with OpcUaStops(url, pki) as stops:
        await stops.stop()  # warm up both paths
        rest(api, "stop")
        lines = table("idle", await scenario(stops, api, n, False, rng))
        for line in lines:
            print(line, flush=True)
        if n_running:
            more = table("running", await scenario(stops, api, n_running, True, rng))
            for line in more:
                print(line, flush=True)
            lines += more
        await stops.stop()
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stops", type=int, default=300, help="stops per path, idle")
    ap.add_argument("--running", type=int, default=30, help="stops per path, running")
    ap.add_argument("--quick", action="store_true", help="60 idle and 10 running stops per path")
    args = ap.parse_args()
    n, n_running = (60, 10) if args.quick else (args.stops, args.running)
    data = Path(tempfile.mkdtemp(prefix="pipebolt-opcuabench-"))
    port = free_port()
    served = Served(data, TOKEN, template=SERVE + f" --opcua --opcua-port {port}", timeout=180)
    try:
        url = f"opc.tcp://127.0.0.1:{port}/pipebolt"
        print(f"pipebolt serve --opcua: {url}, REST {served.api}", flush=True)
        # the client stands for the plant's SCADA station, not for the robot computer's load:
        # at the raised priority of the stop path, as bench/bench_stop_latency.py's client
        with ThreadPoolExecutor(1, initializer=raise_thread_nice) as pool:
            pool.submit(
                asyncio.run, bench(url, served.api, data / "client-pki", n, n_running)
            ).result()
    except Exception:
        tail = "\n".join(served.output().splitlines()[-40:])
        print(f"serve's log, its end:\n{tail}", file=sys.stderr)
        raise
    finally:
        served.close()
        shutil.rmtree(data, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
