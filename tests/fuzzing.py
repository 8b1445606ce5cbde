"""API fuzzing with schemathesis (4.x) against a served OpenAPI document: what
tests/test_fuzz_api.py and bench/bench_fuzz.py share.

`fuzz()` draws requests for every operation of the served document (schemathesis' hypothesis
strategies, valid and invalid data), sends them with the bearer token, and checks each response:
no server error (5xx), a documented status code, the documented content type and a body that
conforms to the response schema. Failures are collected, not raised, so one run reports them all.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import Phase as HPhase
from hypothesis.errors import Unsatisfiable
from schemathesis import checks as st_checks

from controller.config import GainsConfig

# the response checks, by name (schemathesis.checks resolves the registered ones)
CHECKS = [
    st_checks.not_a_server_error,
    st_checks.status_code_conformance,
    st_checks.content_type_conformance,
    st_checks.response_schema_conformance,
]
MODES = (schemathesis.GenerationMode.POSITIVE, schemathesis.GenerationMode.NEGATIVE)


@dataclass
class FuzzReport:
    requests: int = 0
    statuses: Counter = field(default_factory=Counter)
    per_operation: Counter = field(default_factory=Counter)
    server_errors: list[str] = field(default_factory=list)
    schema_failures: list[str] = field(default_factory=list)
    transport_errors: list[str] = field(default_factory=list)
    unsatisfiable: list[str] = field(default_factory=list)

    def add(self, other: FuzzReport) -> None:
        self.requests += other.requests
        self.statuses += other.statuses
        self.per_operation += other.per_operation
        self.server_errors += other.server_errors
        self.schema_failures += other.schema_failures
        self.transport_errors += other.transport_errors
        self.unsatisfiable += other.unsatisfiable


def load_schema(url: str):
    """The OpenAPI document served at url + /openapi.json."""
    return schemathesis.openapi.from_url(f"{url}/openapi.json", timeout=10)


def operations(schema, skip: Iterable[str] = ()) -> list:
    """The schema's operations, without those labelled in `skip` ("POST /api/v1/stop")."""
    out = []
    for result in schema.get_all_operations():
        op = result.ok()
        if f"{op.method.upper()} {op.path}" not in set(skip):
            out.append(op)
    return out


def fuzz(
    url: str,
    token: str,
    *,
    examples: int,
    skip: Iterable[str] = (),
    seed: int | None = 0,
    on_response: Callable[[object, object], None] | None = None,
    deadline_s: float = math.inf,
) -> FuzzReport:
    """`examples` requests per operation and generation mode (valid, invalid data), with the
    bearer token. seed: derandomized (the same requests every run) when given. on_response(case,
    response) is called for each answer. Stops early at time.monotonic() > deadline_s."""
    schema = load_schema(url)
    report = FuzzReport()
    headers = {"Authorization": f"Bearer {token}"}
    for op in operations(schema, skip):
        for mode in MODES:
            label = f"{op.method.upper()} {op.path}"
            _fuzz_one(op, mode, label, url, headers, examples, seed, report, on_response,
                      deadline_s)  # fmt: skip
    return report


def _fuzz_one(op, mode, label, url, headers, examples, seed, report, on_response, deadline_s):
    @settings(
        max_examples=examples,
        derandomize=seed is not None,
        database=None,
        deadline=None,
        phases=[HPhase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(op.as_strategy(generation_mode=mode))
    def run(case) -> None:
        if time.monotonic() > deadline_s:
            return
        try:
            response = case.call(base_url=url, headers=headers, timeout=15)
        except Exception as exc:  # a dropped connection is a server failure too
            report.transport_errors.append(f"{label}: {type(exc).__name__}: {exc}")
            return
        report.requests += 1
        report.statuses[response.status_code] += 1
        report.per_operation[label] += 1
        if on_response is not None:
            on_response(case, response)
        try:
            case.validate_response(response, checks=CHECKS)
        except (Exception, BaseExceptionGroup) as exc:  # schemathesis' FailureGroup
            text = f"{label} {mode.value} -> {response.status_code}: {_short(exc)}"
            bucket = report.server_errors if response.status_code >= 500 else None
            (bucket if bucket is not None else report.schema_failures).append(text)

    try:
        run()
    except Unsatisfiable:  # no invalid request exists (an operation without parameters)
        report.unsatisfiable.append(label)


def _short(exc: BaseException, limit: int = 600) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[:limit] + " ..."


def invalid_gains(gains: dict) -> str:
    """'' when `gains` is a complete, valid GainsConfig set (every value within its Bound);
    else what is wrong."""
    try:
        GainsConfig.model_validate(gains)
    except Exception as exc:
        return _short(exc, 300)
    return ""
