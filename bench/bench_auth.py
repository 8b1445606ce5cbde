"""What authentication and the audit log cost on the stop path.

One real controller process; two API servers in this process on loopback (uvicorn), each with
its own link to it: A as built (roles + audit middleware), B the same app without the audit
middleware (the baseline, in the same run). POST /api/v1/stop is sent to A and B alternately
over kept-alive HTTP connections; measured: the HTTP round trip, and send -> the controller
cycle that applied it (`applied_monotonic`, the same CLOCK_MONOTONIC). Also the cost of
identifying a cached token (server.credentials) with 1 and with 20 tokens in tokens.json.

Run: python bench/bench_auth.py [--stops 300] [--quick]. Prints medians, p99 and ratios.
"""

from __future__ import annotations

import argparse
import http.client
import json
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # helpers.py

from helpers import start_controller

from pipebolt.serve_cmd import free_port
from pipebolt.tokens_file import Role, TokensFile, make_entry
from server.app import create_app
from server.audit_middleware import AuditMiddleware
from server.credentials import Credentials
from server.settings import ServerSettings

TOKEN = "bench-auth-token-0123456789"


def pct(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, round(q / 100 * (len(v) - 1)))]


def serve(app, port: int):
    import uvicorn

    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.05)
    return server, thread


def build(data_dir: Path, link_url: str, audit: bool):
    settings = ServerSettings(token=TOKEN, data_dir=data_dir, link_url=link_url)
    app = create_app(settings)
    if not audit:
        app.user_middleware = [m for m in app.user_middleware if m.cls is not AuditMiddleware]
    return app


def stop_once(conn: http.client.HTTPConnection) -> tuple[float, float]:
    """(HTTP round trip, send -> applied cycle) of one POST /stop, in ms."""
    t0 = time.monotonic()
    conn.request("POST", "/api/v1/stop", headers={"Authorization": f"Bearer {TOKEN}"})
    r = conn.getresponse()
    body = json.loads(r.read())
    t1 = time.monotonic()
    assert r.status == 200, body
    applied = body["data"].get("applied_monotonic")
    return 1e3 * (t1 - t0), (1e3 * (applied - t0) if applied is not None else float("nan"))


def wait_link(port: int) -> None:
    end = time.monotonic() + 30
    while time.monotonic() < end:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
        conn.request("GET", "/api/v1/status", headers={"Authorization": f"Bearer {TOKEN}"})
        if conn.getresponse().status == 200:
            return
        time.sleep(0.2)
    raise TimeoutError(f"server on {port} never reached the controller")


def revoke_latency(port: int, data_dir: Path, rounds: int) -> tuple[int, list[float], list[float]]:
    """Add a token, use it, revoke it (as `pipebolt token revoke` does), request again at once:
    (requests still accepted after a revoke, ms from the revoke's rename to the first 401,
    ms of the first request of a new token: its scrypt)."""
    path = TokensFile.in_dir(data_dir)
    late, to_401, first = 0, [], []
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)

    def status(token: str) -> int:
        conn.request("GET", "/api/v1/status", headers={"Authorization": f"Bearer {token}"})
        r = conn.getresponse()
        r.read()
        return r.status

    for i in range(rounds):
        secret = f"revoke-me-{i:03d}-0123456789abcdef"
        with path.editing() as entries:
            entries.append(make_entry(f"r{i}", Role.VIEWER, secret))
        t0 = time.monotonic()
        assert status(secret) == 200
        first.append(1e3 * (time.monotonic() - t0))
        with path.editing() as entries:
            entries[:] = [e for e in entries if e.name != f"r{i}"]
        t0 = time.monotonic()
        while status(secret) == 200:
            late += 1
        to_401.append(1e3 * (time.monotonic() - t0))
    return late, to_401, first


def identify_cost(tmp: Path, n_tokens: int, calls: int = 20000) -> float:
    """Median microseconds of one cached-token lookup with n_tokens in tokens.json."""
    path = tmp / f"tokens-{n_tokens}.json"
    secrets_ = [f"bench-token-{i:03d}-0123456789abcdef" for i in range(n_tokens)]
    with TokensFile(path).editing() as entries:
        entries += [make_entry(f"t{i}", Role.OPERATOR, s) for i, s in enumerate(secrets_)]
    creds = Credentials(path)
    for s in secrets_:
        assert creds.verify(s) is not None  # pays the KDF, fills the cache
    token = secrets_[-1]
    samples = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(calls):
            creds.lookup_cached(token)
        samples.append(1e6 * (time.perf_counter() - t0) / calls)
    return statistics.median(samples)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stops", type=int, default=300)
    ap.add_argument("--quick", action="store_true", help="60 stops, 2000 lookups")
    args = ap.parse_args()
    stops = 60 if args.quick else args.stops
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        proc, url = start_controller(tmp / "ctl")
        try:
            servers = {}
            for name, audit in (("A", True), ("B", False)):
                port = free_port()
                (tmp / name).mkdir()
                servers[name] = (serve(build(tmp / name, url, audit), port), port)
                wait_link(port)
            conns = {n: http.client.HTTPConnection("127.0.0.1", p, timeout=10)
                     for n, (_, p) in servers.items()}  # fmt: skip
            rtt: dict[str, list[float]] = {"A": [], "B": []}
            applied: dict[str, list[float]] = {"A": [], "B": []}
            for _ in range(10):  # warm-up
                for c in conns.values():
                    stop_once(c)
            for i in range(stops):
                order = ("A", "B") if i % 2 == 0 else ("B", "A")
                for n in order:
                    a, b = stop_once(conns[n])
                    rtt[n].append(a)
                    applied[n].append(b)
                    time.sleep(0.002)
            revoke = revoke_latency(servers["A"][1], tmp / "A", 5 if args.quick else 20)
            for (server, thread), _ in servers.values():
                server.should_exit = True
                thread.join(10)
            audited = len(__import__("sqlite3").connect(tmp / "A" / "runs.sqlite")
                          .execute("SELECT id FROM audit").fetchall())  # fmt: skip
        finally:
            proc.terminate()
            proc.wait(20)
        lookups = {n: identify_cost(tmp, n, 2000 if args.quick else 20000) for n in (1, 20)}
    print(f"POST /api/v1/stop, {stops} each, A/B interleaved, one real controller process")
    for label, data in (("HTTP round trip      ", rtt), ("send -> applied cycle", applied)):
        a50, b50 = statistics.median(data["A"]), statistics.median(data["B"])
        a99, b99 = pct(data["A"], 99), pct(data["B"], 99)
        print(
            f"{label}: with audit p50 {a50:.3f} ms p99 {a99:.3f} ms | without p50 {b50:.3f} ms "
            f"p99 {b99:.3f} ms | ratio p50 x{a50 / b50:.3f} p99 x{a99 / b99:.3f}"
        )
    print(f"audit rows written by A: {audited} (expected {stops + 10})")
    late, to_401, first = revoke
    print(
        f"revoke ({len(to_401)} rounds): {late} requests accepted after the file changed; "
        f"rename -> first 401 p50 {statistics.median(to_401):.2f} ms max {max(to_401):.2f} ms "
        f"(one request); a new token's first request (scrypt) p50 {statistics.median(first):.1f} ms"
    )
    for n, us in lookups.items():
        print(f"identify a cached token, {n:2d} tokens in tokens.json: {us:.2f} us per request")
    return 0


if __name__ == "__main__":
    sys.exit(main())
