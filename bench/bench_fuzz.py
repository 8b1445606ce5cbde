"""API fuzzing while an assembly runs: schemathesis requests (valid and invalid data, with the
bearer token) against `pipebolt serve` on the simulator, every operation of the served OpenAPI
document but POST /stop and /calibrate (they would end or replace the assembly; the CI test
tests/test_fuzz_api.py fuzzes them). A keeper starts a new assembly whenever the last one ended.

Reports: requests, status codes, server errors (5xx), responses that break the schema
(status code, content type, body), the share of requests sent while an assembly ran, and that
no invalid gains were ever applied: every PUT /gains answer, GET /gains and gains.json read
every 0.1 s, and the gains at the end, checked against controller.config.GainsConfig's bounds.

Run: python bench/bench_fuzz.py [--examples 130] [--quick]. Prints figures; exit 1 on a miss.
"""

from __future__ import annotations

import argparse
import json
import secrets
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # helpers.py

from fuzzing import fuzz, invalid_gains
from helpers import Served, api_json

SKIP = ("POST /api/v1/stop", "POST /api/v1/calibrate")


class Keeper(threading.Thread):
    """Keeps an assembly running: reset + start whenever the controller is not running."""

    def __init__(self, served: Served):
        super().__init__(daemon=True)
        self.served, self.stop_flag = served, threading.Event()
        self.running_checks = self.checks = self.starts = 0

    def run(self) -> None:
        api, token = self.served.api, self.served.token
        while not self.stop_flag.is_set():
            body = api_json("GET", api + "/status", token)[1]
            self.checks += 1
            state = body.get("state") if isinstance(body, dict) else None
            if state in ("running", "calibrating"):  # a run calibrates first
                self.running_checks += 1
            elif state in ("idle", "stopped", "fault"):
                api_json("POST", api + "/reset", token)
                if api_json("POST", api + "/start", token, {})[0] == 200:
                    self.starts += 1
            self.stop_flag.wait(0.5)


class GainsWatch(threading.Thread):
    """Reads GET /gains and gains.json every 0.1 s; keeps every invalid set it ever sees."""

    def __init__(self, served: Served, data_dir: Path):
        super().__init__(daemon=True)
        self.served, self.path = served, data_dir / "gains.json"
        self.stop_flag = threading.Event()
        self.reads, self.invalid = 0, []

    def check(self, where: str, gains) -> None:
        self.reads += 1
        why = invalid_gains(gains) if isinstance(gains, dict) else f"not an object: {gains!r}"
        if why:
            self.invalid.append(f"{where}: {why}")

    def run(self) -> None:
        while not self.stop_flag.is_set():
            status, body = api_json("GET", self.served.api + "/gains", self.served.token)
            if status == 200:
                self.check("GET /gains", body)
            if self.path.exists():
                try:
                    self.check("gains.json", json.loads(self.path.read_text()))
                except json.JSONDecodeError as exc:  # written atomically: never half a file
                    self.invalid.append(f"gains.json unreadable: {exc}")
            self.stop_flag.wait(0.1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=130, help="per operation and mode")
    ap.add_argument("--quick", action="store_true", help="10 per operation and mode")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    examples = 10 if args.quick else args.examples
    data_dir = Path(tempfile.mkdtemp(prefix="bench-fuzz-"))
    served = Served(data_dir, secrets.token_hex(16), timeout=180)
    keeper, watch = Keeper(served), GainsWatch(served, data_dir)
    applied: list[str] = []

    def on_response(case, response) -> None:
        if case.method.upper() == "PUT" and response.status_code == 200:
            applied.append(response.text)
            watch.check("PUT /gains answer", response.json())

    try:
        keeper.start()
        watch.start()
        t0 = time.perf_counter()
        report = fuzz(served.url, served.token, examples=examples, skip=SKIP, seed=args.seed,
                      on_response=on_response)  # fmt: skip
        wall = time.perf_counter() - t0
        keeper.stop_flag.set()
        watch.stop_flag.set()
        keeper.join()
        watch.join()
        final = api_json("GET", served.api + "/gains", served.token)[1]
        watch.check("GET /gains at the end", final)
        alive = api_json("GET", served.api + "/status", served.token)[0]
    finally:
        served.close()
    log = served.output()
    errors_in_log = log.count("Traceback")
    print(f"requests: {report.requests} in {wall:.0f} s ({report.requests / wall:.1f}/s), "
          f"{examples} per operation and mode, seed {args.seed}")  # fmt: skip
    print(f"status codes: {dict(sorted(report.statuses.items()))}")
    print(f"per operation: {dict(report.per_operation)}")
    running = keeper.running_checks / max(1, keeper.checks)
    print(f"assembly running at {100 * running:.0f} % of the keeper's status polls "
          f"({keeper.starts} assemblies started)")  # fmt: skip
    print(f"server errors (5xx): {len(report.server_errors)}")
    print(f"schema failures (status, content type, body): {len(report.schema_failures)}")
    print(f"transport errors (no answer): {len(report.transport_errors)}")
    print(f"gains accepted by PUT: {len(applied)}; gains reads checked: {watch.reads}; "
          f"invalid sets seen: {len(watch.invalid)}")  # fmt: skip
    print(f"server alive at the end: {alive == 200}; tracebacks in serve.log: {errors_in_log}")
    for line in (report.server_errors + report.schema_failures + report.transport_errors)[:10]:
        print("  ", line[:400])
    for line in watch.invalid[:5]:
        print("  ", line[:400])
    if errors_in_log:  # the first one, as the serve log has it
        start = log.index("Traceback")
        print("first traceback in serve.log:\n" + log[max(0, start - 300) : start + 2500])
    ok = (
        report.requests >= (2000 if examples >= 130 else 1)
        and not report.server_errors
        and not report.schema_failures
        and not report.transport_errors
        and not watch.invalid
        and alive == 200
    )
    print("target (>= 2000 requests, 0 5xx, 0 schema failures, no invalid gains):",
          "met" if ok else "MISSED")  # fmt: skip
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
