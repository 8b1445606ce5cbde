"""Roles on every route (server.auth): 401 without or with a wrong credential, 403 for a role
too small, the cookie only for GET and websockets, tokens.json reloaded on change, the
constant-time comparisons, and the lease hook. Against the fake controller link of
test_server_api (the real link: test_e2e_api)."""

from __future__ import annotations

import hmac
import shutil
import time

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect
from test_server_api import API, TOKEN, FakeLink, _wait

import pipebolt.tokens_file as tokens_file
from pipebolt.tokens_file import Role, TokensFile, make_entry
from server.app import create_app
from server.auth import role_table
from server.settings import ServerSettings

ROLE_TOKENS = {
    "ann": (Role.VIEWER, "ann-viewer-token-0123456789abcdef"),
    "bob": (Role.OPERATOR, "bob-operator-token-0123456789abcdef"),
    "eve": (Role.ENGINEER, "eve-engineer-token-0123456789abcdef"),
}
# the role table of README "Remote surface station: roles and tokens": (method, path) -> role
EXPECTED_ROLES = {
    ("GET", "/status"): "viewer",
    ("GET", "/config"): "viewer",
    ("GET", "/gains"): "viewer",
    ("GET", "/runs"): "viewer",
    ("GET", "/runs/{run_id}"): "viewer",
    ("GET", "/runs/{run_id}/telemetry.csv"): "viewer",
    ("GET", "/runs/{run_id}/run.mcap"): "viewer",
    ("WEBSOCKET", "/telemetry"): "viewer",
    ("GET", "/whoami"): "viewer",
    ("POST", "/session"): "viewer",
    ("POST", "/stop"): "viewer",
    ("POST", "/heartbeat"): "viewer",
    ("POST", "/resume"): "operator",
    ("POST", "/start"): "operator",
    ("POST", "/calibrate"): "operator",
    ("POST", "/reset"): "operator",
    ("PUT", "/gains"): "engineer",
    ("GET", "/audit"): "engineer",
}
OPEN_READS = {k for k, v in EXPECTED_ROLES.items() if k[0] in ("GET", "WEBSOCKET")} - {
    ("GET", "/whoami"),
    ("GET", "/audit"),
}
BODIES = {("PUT", "/gains"): {"filter_cutoff_hz": 40.0}}


@pytest.fixture(scope="module")
def tokens_dir(tmp_path_factory):
    """A data dir whose tokens.json holds a viewer, an operator and an engineer (scrypt once)."""
    d = tmp_path_factory.mktemp("tokens")
    with TokensFile.in_dir(d).editing() as entries:
        entries += [make_entry(n, role, tok) for n, (role, tok) in ROLE_TOKENS.items()]
    return d


@pytest.fixture
def data_dir(tokens_dir, tmp_path):
    shutil.copy(tokens_dir / "tokens.json", tmp_path / "tokens.json")
    return tmp_path


def _client(data_dir, link, **settings) -> TestClient:
    s = ServerSettings(token=TOKEN, data_dir=data_dir, reconnect_s=0.05, **settings)
    return TestClient(create_app(s, link=link))


@pytest.fixture
def link() -> FakeLink:
    return FakeLink()


@pytest.fixture
def client(data_dir, link):
    with _client(data_dir, link) as c:
        _wait(lambda: link.connected)
        yield c


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def _call(c: TestClient, method: str, path: str, headers: dict) -> tuple[int, dict]:
    """(status, body) of one route; websockets: 101 when accepted, else its close code."""
    url = API + path.replace("{run_id}", "1")
    if method == "WEBSOCKET":
        try:
            with c.websocket_connect(url, headers=headers) as ws:
                ws.receive_json()
                return 101, {}
        except WebSocketDisconnect as exc:
            return exc.code, {"detail": exc.reason}
    r = c.request(method, url, headers=headers, json=BODIES.get((method, path)))
    return r.status_code, (r.json() if r.content and "json" in r.headers["content-type"] else {})


def test_every_route_has_the_documented_role(client) -> None:
    table = {(m, p.removeprefix(API)): role.label for m, p, role, _ in role_table(client.app)}
    assert table == EXPECTED_ROLES
    openapi = client.get("/openapi.json").json()["paths"]
    for (method, path), role in EXPECTED_ROLES.items():
        if method == "WEBSOCKET":
            continue
        op = openapi[API + path][method.lower()]
        assert op["x-pipebolt-role"] == role and f"Role: at least {role}" in op["description"]
        assert "401" in op["responses"], (method, path)
        assert ("403" in op["responses"]) == (role != "viewer"), (method, path)


CALLERS = [("nobody", None), ("wrong", "not-a-token-0123456789"), *ROLE_TOKENS.items()]


@pytest.mark.parametrize(("method", "path"), sorted(EXPECTED_ROLES))
def test_role_matrix(client, link, method, path) -> None:
    """Every route against no token, a wrong one and each role: 401, 403 or let through."""
    needed = Role[EXPECTED_ROLES[(method, path)].upper()]
    for caller, token_info in CALLERS:
        link.state = "idle"
        token = token_info if isinstance(token_info, str) or token_info is None else token_info[1]
        headers = bearer(token) if token else {}
        status, body = _call(client, method, path, headers)
        if token_info is None or caller == "wrong":
            if method == "WEBSOCKET":
                assert status == 1008, (caller, status)
            else:
                assert status == 401, (caller, status, body)
                want = "missing bearer token" if caller == "nobody" else "missing or wrong"
                assert body["detail"].startswith(want)
            continue
        role = token_info[0]
        if role < needed:
            if method == "WEBSOCKET":
                assert status == 1008
                continue
            assert status == 403, (caller, status, body)
            assert body == {
                "detail": f"needs the {needed.label} role; token {caller!r} has {role.label}",
                "needed_role": needed.label,
                "role": role.label,
            }
        else:
            assert status not in (401, 403), (caller, method, path, status, body)
            let_through = (101, 200, 204, 404) + ((409,) if path == "/resume" else ())  # idle
            assert status in let_through, (caller, method, path, status, body)


def test_401_carries_www_authenticate(client) -> None:
    for headers in ({}, bearer("wrong-token-0123456789"), {"Authorization": f"Basic {TOKEN}"}):
        r = client.post(f"{API}/start", headers=headers)
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"


def test_env_token_is_the_engineer(client) -> None:
    r = client.get(f"{API}/whoami", headers=bearer(TOKEN))
    assert r.status_code == 200
    body = r.json()
    assert body["name"] == "engineer" and body["role"] == "engineer"
    assert f"PUT {API}/gains" in body["allowed"] and body["reads_open"] is False


def test_whoami_lists_what_the_role_may_do(client) -> None:
    body = client.get(f"{API}/whoami", headers=bearer(ROLE_TOKENS["ann"][1])).json()
    assert body["name"] == "ann" and body["role"] == "viewer"
    assert f"POST {API}/stop" in body["allowed"] and f"GET {API}/status" in body["allowed"]
    assert f"POST {API}/start" not in body["allowed"]
    bob = client.get(f"{API}/whoami", headers=bearer(ROLE_TOKENS["bob"][1])).json()
    assert f"POST {API}/start" in bob["allowed"] and f"PUT {API}/gains" not in bob["allowed"]


# ---- browser: the cookie ------------------------------------------------------------------
def test_session_sets_a_strict_httponly_cookie(client) -> None:
    r = client.post(f"{API}/session", headers=bearer(ROLE_TOKENS["bob"][1]))
    assert r.status_code == 200 and r.json()["role"] == "operator"
    cookie = r.headers["set-cookie"]
    assert cookie.startswith(f"pipebolt_token={ROLE_TOKENS['bob'][1]};")
    for part in ("HttpOnly", "Path=/", "SameSite=strict"):
        assert part.lower() in cookie.lower(), cookie
    assert "secure" not in cookie.lower()  # plain http
    assert client.post(f"{API}/session").status_code == 401
    r = client.delete(f"{API}/session")
    assert r.status_code == 204 and 'pipebolt_token=""' in r.headers["set-cookie"]


def test_session_cookie_is_secure_over_tls(data_dir, link) -> None:
    s = ServerSettings(token=TOKEN, data_dir=data_dir, reconnect_s=0.05)
    with TestClient(create_app(s, link=link), base_url="https://testserver") as c:
        r = c.post(f"{API}/session", headers=bearer(TOKEN))
    assert r.status_code == 200 and "secure" in r.headers["set-cookie"].lower()


def test_cookie_and_query_token_only_for_get_and_websockets(client, link) -> None:
    operator = ROLE_TOKENS["bob"][1]
    client.cookies.set("pipebolt_token", operator)
    try:
        assert client.get(f"{API}/status").status_code == 200
        with client.websocket_connect(f"{API}/telemetry") as ws:
            assert ws.receive_json()["type"] == "stream"
        link.requests.clear()
        for path in ("start", "calibrate", "reset", "stop"):
            assert client.post(f"{API}/{path}").status_code == 401, path  # no CSRF by cookie
        assert client.put(f"{API}/gains", json={"filter_cutoff_hz": 40}).status_code == 401
        assert link.requests == []
    finally:
        client.cookies.clear()
    assert client.get(f"{API}/status?token={operator}").status_code == 200
    client.cookies.set("pipebolt_token", operator)
    try:  # another site's page opening the websocket with our cookie: refused
        evil = {"origin": "http://evil.example"}
        with (
            pytest.raises(WebSocketDisconnect) as exc,
            client.websocket_connect(f"{API}/telemetry", headers=evil),
        ):
            pass
        assert exc.value.code == 1008
        same = {"origin": "http://testserver"}
        with client.websocket_connect(f"{API}/telemetry", headers=same) as ws:
            assert ws.receive_json()["type"] == "stream"
    finally:
        client.cookies.clear()
    assert client.post(f"{API}/start?token={operator}").status_code == 401
    assert client.post(f"{API}/start", headers=bearer(operator)).status_code == 200


# ---- tokens.json: reloaded while running ----------------------------------------------------
def test_revoke_and_add_take_effect_without_restart(client, data_dir) -> None:
    ann = bearer(ROLE_TOKENS["ann"][1])
    assert client.get(f"{API}/status", headers=ann).status_code == 200
    with TokensFile.in_dir(data_dir).editing() as entries:  # what `pipebolt token revoke` does
        entries[:] = [e for e in entries if e.name != "ann"]
    t0 = time.perf_counter()
    assert client.get(f"{API}/status", headers=ann).status_code == 401  # the very next request
    assert time.perf_counter() - t0 < 5.0
    new = "zoe-new-token-0123456789abcdef0123"
    with TokensFile.in_dir(data_dir).editing() as entries:
        entries.append(make_entry("zoe", Role.OPERATOR, new))
    assert client.post(f"{API}/start", headers=bearer(new)).status_code == 200
    assert client.get(f"{API}/status", headers=bearer(ROLE_TOKENS["bob"][1])).status_code == 200


def test_file_gone_bad_while_running_keeps_the_last_good_set(client, data_dir) -> None:
    bob = bearer(ROLE_TOKENS["bob"][1])
    (data_dir / "tokens.json").write_text("{ not json")
    r = client.get(f"{API}/status", headers=bob)
    assert r.status_code == 200
    problem = r.json()["credentials_problem"]
    assert problem.startswith(f"{data_dir / 'tokens.json'}: not JSON") and "allowed" in problem


def test_the_kdf_is_paid_once_per_token(client, monkeypatch) -> None:
    calls = []
    real = tokens_file.kdf
    monkeypatch.setattr(tokens_file, "kdf", lambda *a: calls.append(1) or real(*a))
    bob = bearer(ROLE_TOKENS["bob"][1])
    for _ in range(3):
        assert client.get(f"{API}/status", headers=bob).status_code == 200
    assert len(calls) == len(ROLE_TOKENS)  # the first request: every entry, once
    wrong = bearer("wrong-token-0123456789-abcdef")
    for _ in range(3):
        assert client.get(f"{API}/status", headers=wrong).status_code == 401
    assert len(calls) == 2 * len(ROLE_TOKENS)  # a wrong token once too, then remembered


def test_comparisons_are_constant_time(client, monkeypatch) -> None:
    """Tokens are only ever compared with hmac.compare_digest: a new token's scrypt against
    every file entry's hash (no early exit), a cached one's keyed HMAC once."""
    import server.credentials as credentials_mod

    compared: list[tuple[bytes, bytes]] = []
    real = hmac.compare_digest

    def counting(a, b):
        compared.append((a, b))
        return real(a, b)

    monkeypatch.setattr(credentials_mod.hmac, "compare_digest", counting)
    creds = client.app.state.credentials
    assert creds.verify(ROLE_TOKENS["eve"][1]).name == "eve"  # fresh: every entry
    assert len(compared) == len(ROLE_TOKENS)
    compared.clear()
    assert creds.verify(ROLE_TOKENS["eve"][1]).name == "eve"  # cached: its HMAC, once
    assert creds.verify(TOKEN).name == "engineer"
    assert len(compared) == 2 and all(len(a) == len(b) == 32 for a, b in compared)
    compared.clear()
    assert creds.verify("wrong-token-0123456789-abcdef") is None  # every entry again
    assert len(compared) == len(ROLE_TOKENS)


def test_the_lease_hook_sees_every_identified_request(client) -> None:
    seen = []
    client.app.state.renew_lease = seen.append
    client.get(f"{API}/status", headers=bearer(ROLE_TOKENS["ann"][1]))
    client.post(f"{API}/stop", headers=bearer(TOKEN))
    client.post(f"{API}/start")  # anonymous: no renewal
    with client.websocket_connect(f"{API}/telemetry", headers=bearer(ROLE_TOKENS["bob"][1])):
        pass
    assert [(i.name, i.role.label) for i in seen] == [
        ("ann", "viewer"),
        ("engineer", "engineer"),
        ("bob", "operator"),
    ]


def test_no_credentials_at_all_is_refused(tmp_path) -> None:
    with pytest.raises(ValueError, match=r"no tokens: .*pipebolt token add"):
        create_app(ServerSettings(data_dir=tmp_path), link=FakeLink())


def test_open_reads_still_need_roles_for_the_rest(data_dir, link) -> None:
    with _client(data_dir, link, protect_reads=False) as c:
        _wait(lambda: link.connected)
        for method, path in sorted(OPEN_READS):
            status, _ = _call(c, method, path, {})
            assert status in (101, 200, 404), (method, path, status)
        assert c.get(f"{API}/whoami").status_code == 401
        assert c.post(f"{API}/stop").status_code == 401
        r = c.get(f"{API}/whoami", headers=bearer(ROLE_TOKENS["ann"][1]))
        assert r.json()["reads_open"] is True
