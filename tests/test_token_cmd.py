"""`pipebolt token add|list|revoke` as a user runs them (subprocess), and `pipebolt serve` with
an invalid credentials file: a clear `file: what is wrong: what is allowed`, exit 2, no
traceback."""

from __future__ import annotations

import json
import os
import stat

import pytest
from helpers import cli

from pipebolt.tokens_file import Role
from server.credentials import Credentials


def token(*args: str):
    return cli("token", *args, timeout=60)


def test_add_prints_the_token_once_as_the_last_line(tmp_path) -> None:
    r = token("add", "alice", "--role", "operator", "--data-dir", str(tmp_path))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    secret = lines[-1]
    assert len(secret) >= 40 and " " not in secret
    assert "alice" in lines[0] and "operator" in lines[0]
    path = tmp_path / "tokens.json"
    assert secret not in path.read_text()  # stored hashed only
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    who = Credentials(path).verify(secret)
    assert who is not None and (who.name, who.role) == ("alice", Role.OPERATOR)
    assert Credentials(path).verify(secret[:-1] + "x") is None


def test_list_shows_names_roles_created_never_secrets(tmp_path) -> None:
    d = str(tmp_path)
    secrets_ = []
    for name, role in (("ann", "viewer"), ("surface-station-1", "engineer")):
        r = token("add", name, "--role", role, "--data-dir", d)
        assert r.returncode == 0, r.stderr
        secrets_.append(r.stdout.strip().splitlines()[-1])
    r = token("list", "--data-dir", d)
    assert r.returncode == 0
    rows = [line.split() for line in r.stdout.strip().splitlines()]
    assert rows[0] == ["name", "role", "created"]
    assert [row[:2] for row in rows[1:]] == [["ann", "viewer"], ["surface-station-1", "engineer"]]
    stored = json.loads((tmp_path / "tokens.json").read_text())["tokens"]
    for leaked in [*secrets_, *(t["hash"] for t in stored), *(t["salt"] for t in stored)]:
        assert leaked not in r.stdout + r.stderr


def test_revoke(tmp_path) -> None:
    d = str(tmp_path)
    secret = token("add", "bob", "--role", "viewer", "--data-dir", d).stdout.split()[-1]
    token("add", "carl", "--role", "viewer", "--data-dir", d)
    r = token("revoke", "bob", "--data-dir", d)
    assert r.returncode == 0 and "revoked token 'bob'" in r.stdout
    assert Credentials(tmp_path / "tokens.json").verify(secret) is None
    assert "bob" not in token("list", "--data-dir", d).stdout
    r = token("revoke", "bob", "--data-dir", d)
    assert r.returncode == 2
    assert f"{tmp_path / 'tokens.json'}: no token named 'bob': tokens: carl" in r.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["add", "x", "--role", "admin"], "role 'admin': allowed: viewer, operator, engineer"),
        (["add", "has space", "--role", "viewer"], "token name 'has space': allowed: 1-32"),
        (["add", "_bad", "--role", "viewer"], "allowed: 1-32 characters"),
        (["add", "engineer", "--role", "viewer"], "token name 'engineer' is reserved"),
        (["add", "a" * 33, "--role", "viewer"], "allowed: 1-32 characters"),
    ],
)
def test_invalid_name_or_role(tmp_path, args, message) -> None:
    r = token(*args, "--data-dir", str(tmp_path))
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert message in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "tokens.json").exists()  # nothing written


def test_add_twice_is_refused(tmp_path) -> None:
    d = str(tmp_path)
    assert token("add", "dora", "--role", "viewer", "--data-dir", d).returncode == 0
    r = token("add", "dora", "--role", "engineer", "--data-dir", d)
    assert r.returncode == 2 and "token 'dora' already exists" in r.stderr
    assert "revoke it first" in r.stderr
    assert token("list", "--data-dir", d).stdout.count("dora") == 1


BAD_FILES = [
    ("{ not json", "not JSON (Expecting property name enclosed in double quotes"),
    ('{"tokens": []}', "not a version 1 tokens file"),
    ('{"version": 1, "tokens": {}}', "'tokens' is not a list"),
    ('{"version": 1, "tokens": [{"name": "x"}]}', "tokens[0]: missing role, created, kdf"),
]


@pytest.mark.parametrize(("text", "what"), BAD_FILES)
def test_serve_refuses_an_invalid_credentials_file(tmp_path, text, what) -> None:
    path = tmp_path / "tokens.json"
    path.write_text(text)
    r = cli("serve", "--data-dir", str(tmp_path), "--api-port", "0", "--viser-port", "0")
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert f"{path}: {what}" in r.stderr and "allowed: " in r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    assert "controller ready" not in r.stdout  # refused before the arm's process starts


def test_serve_refuses_a_bad_role_in_the_file(tmp_path) -> None:
    d = str(tmp_path)
    assert token("add", "eve", "--role", "viewer", "--data-dir", d).returncode == 0
    path = tmp_path / "tokens.json"
    data = json.loads(path.read_text())
    data["tokens"][0]["role"] = "superuser"
    path.write_text(json.dumps(data))
    r = cli("serve", "--data-dir", d, "--api-port", "0", "--viser-port", "0")
    assert r.returncode == 2
    assert f"{path}: tokens[0]: role 'superuser': allowed: viewer, operator, engineer" in r.stderr
    assert "Traceback" not in r.stderr
