"""A short schemathesis run against a real `pipebolt serve` (the server and its controller
process on the simulator) with the bearer token: every operation of the served OpenAPI document,
valid and invalid data, no server error and every response as documented. The long run while an
assembly moves is bench/bench_fuzz.py."""

from __future__ import annotations

import json
import secrets

import pytest
from fuzzing import fuzz, invalid_gains
from helpers import Served, api_json

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    s = Served(tmp_path_factory.mktemp("fuzz"), secrets.token_hex(16))
    yield s
    s.close()


def test_the_api_survives_generated_requests(served):
    report = fuzz(served.url, served.token, examples=4)
    assert report.requests >= 60, report.per_operation
    assert not report.transport_errors, report.transport_errors[:5]
    assert not report.server_errors, report.server_errors[:5]
    assert not report.schema_failures, report.schema_failures[:5]
    status, gains = api_json("GET", served.api + "/gains", served.token)
    assert status == 200 and invalid_gains(gains) == ""
    path = served.log.parent / "gains.json"
    if path.exists():
        assert invalid_gains(json.loads(path.read_text())) == ""
