"""Named API tokens with roles, in the data directory (tokens.json), stored hashed.

A token is 32 random bytes (URL-safe base64), shown once by `pipebolt token add`. The file
keeps, per token: its name, role, creation time, and scrypt(token, salt) with a per-token
random salt and the scrypt parameters (so they can be raised later without breaking old
entries). Written atomically (a temporary file, fsync, rename) with mode 0600, under a lock
file so two `pipebolt token` commands never lose each other's change. The server only reads it.

    {"version": 1, "tokens": [{"name": "alice", "role": "operator",
      "created": "2026-01-01T00:00:00.000+00:00", "kdf": "scrypt", "n": 16384, "r": 8, "p": 1,
      "salt": "<hex>", "hash": "<hex>"}]}
"""

from __future__ import annotations

import contextlib
import enum
import fcntl
import hashlib
import hmac
import json
import os
import re
import secrets
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from controller.errors import ConfigError

from .runstore import now_iso

FILE_NAME = "tokens.json"
VERSION = 1
NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,31}")
NAME_RULE = "1-32 characters: letters, digits, '_', '.', '-', starting with a letter or digit"
# the names the server gives itself: PIPEBOLT_TOKEN / --token, unauthenticated, the controller
RESERVED_NAMES = ("engineer", "controller", "-")
SCRYPT = {"n": 2**14, "r": 8, "p": 1}  # ~16 MB, ~50 ms on one core: paid once per token
MAXMEM = 64 * 2**20


class Role(enum.IntEnum):
    """What a token may do; each role may do everything the smaller ones may."""

    VIEWER = 1  # status, config, runs and their downloads, telemetry, the 3D view, stop
    OPERATOR = 2  # start, calibrate, reset
    ENGINEER = 3  # gains, configuration, the audit log

    @property
    def label(self) -> str:
        return self.name.lower()

    @classmethod
    def parse(cls, text: str) -> Role:
        try:
            return cls[str(text).upper()]
        except KeyError:
            raise ConfigError(f"role {text!r}: allowed: {role_names()}", "role") from None


def role_names() -> str:
    return ", ".join(r.label for r in Role)


class TokensFileError(ConfigError):
    """The credentials file is unreadable or invalid: `<file>: what is wrong: what is allowed`."""


@dataclass(frozen=True)
class TokenEntry:
    name: str
    role: Role
    created: str
    salt: bytes
    hash: bytes
    n: int = SCRYPT["n"]
    r: int = SCRYPT["r"]
    p: int = SCRYPT["p"]

    def digest(self, token: str) -> bytes:
        """scrypt of a presented token with this entry's salt and parameters."""
        return kdf(token, self.salt, self.n, self.r, self.p)

    def matches(self, token: str) -> bool:
        return hmac.compare_digest(self.digest(token), self.hash)

    def as_json(self) -> dict:
        return {
            "name": self.name,
            "role": self.role.label,
            "created": self.created,
            "kdf": "scrypt",
            "n": self.n,
            "r": self.r,
            "p": self.p,
            "salt": self.salt.hex(),
            "hash": self.hash.hex(),
        }


def kdf(token: str, salt: bytes, n: int, r: int, p: int) -> bytes:
    return hashlib.scrypt(token.encode(), salt=salt, n=n, r=r, p=p, maxmem=MAXMEM, dklen=32)


def check_name(name: str) -> str:
    if not NAME_RE.fullmatch(name or ""):
        raise ConfigError(f"token name {name!r}: allowed: {NAME_RULE}", "name")
    if name in RESERVED_NAMES:
        raise ConfigError(
            f"token name {name!r} is reserved ('engineer' is PIPEBOLT_TOKEN / --token); "
            "choose another",
            "name",
        )
    return name


def new_token() -> str:
    return secrets.token_urlsafe(32)


def make_entry(name: str, role: Role, token: str) -> TokenEntry:
    salt = secrets.token_bytes(16)
    return TokenEntry(check_name(name), role, now_iso(), salt, kdf(token, salt, **SCRYPT))


class TokensFile:
    """tokens.json in a data directory."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    @classmethod
    def in_dir(cls, data_dir: str | Path) -> TokensFile:
        return cls(Path(data_dir) / FILE_NAME)

    def load(self) -> list[TokenEntry]:
        """The entries ([] when the file does not exist); TokensFileError when it is invalid."""
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return []
        except OSError as exc:
            raise self._error(f"cannot read it ({exc.strerror})", "a readable file") from None
        except UnicodeDecodeError as exc:  # binary garbage: a clear error, not a traceback
            raise self._error(
                f"not text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start} is not UTF-8)",
                FORMAT,
            ) from None
        return parse(self.path, text)

    def signature(self) -> tuple[int, int, int] | None:
        """What changes when the file is replaced or rewritten (None: no file)."""
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return None
        return (st.st_ino, st.st_mtime_ns, st.st_size)

    @contextlib.contextmanager
    def editing(self) -> Iterator[list[TokenEntry]]:
        """Read-modify-write under the lock: change the yielded list, it is saved on exit."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        lock = self.path.with_name(self.path.name + ".lock")
        with open(lock, "w") as held:
            fcntl.flock(held, fcntl.LOCK_EX)
            entries = self.load()
            yield entries
            self._write(entries)

    def _write(self, entries: list[TokenEntry]) -> None:
        body = {"version": VERSION, "tokens": [e.as_json() for e in entries]}
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(body, indent=2) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)
        with contextlib.suppress(OSError):  # the rename itself durable
            dir_fd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)

    def _error(self, what: str, allowed: str) -> TokensFileError:
        return TokensFileError(f"{self.path}: {what}: {allowed}")


ENTRY_KEYS = ("name", "role", "created", "kdf", "n", "r", "p", "salt", "hash")
FORMAT = (
    'allowed: {"version": 1, "tokens": [...]}, each token with '
    + ", ".join(ENTRY_KEYS)
    + " (written by `pipebolt token add`)"
)


def parse(path: Path, text: str) -> list[TokenEntry]:
    """The entries of a tokens file's text; TokensFileError naming what is wrong."""

    def bad(what: str, allowed: str = FORMAT) -> TokensFileError:
        return TokensFileError(f"{path}: {what}: {allowed}")

    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise bad(f"not JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    if not isinstance(data, dict) or data.get("version") != VERSION:
        raise bad("not a version 1 tokens file")
    if not isinstance(data.get("tokens"), list):
        raise bad("'tokens' is not a list")
    entries: list[TokenEntry] = []
    for i, item in enumerate(data["tokens"]):
        entry = _entry(item, lambda what, allowed=FORMAT, i=i: bad(f"tokens[{i}]: {what}", allowed))
        if any(e.name == entry.name for e in entries):
            raise bad(f"tokens[{i}]: name {entry.name!r} appears twice", "each name once")
        entries.append(entry)
    return entries


def _entry(item: object, bad) -> TokenEntry:
    if not isinstance(item, dict):
        raise bad("not an object")
    missing = [k for k in ENTRY_KEYS if k not in item]
    if missing:
        raise bad(f"missing {', '.join(missing)}")
    name = item["name"]
    if not isinstance(name, str) or not NAME_RE.fullmatch(name) or name in RESERVED_NAMES:
        raise bad(f"name {name!r}", f"allowed: {NAME_RULE}, not {', '.join(RESERVED_NAMES)}")
    try:
        role = Role.parse(item["role"])
    except ConfigError:
        raise bad(f"role {item['role']!r}", f"allowed: {role_names()}") from None
    if item["kdf"] != "scrypt":
        raise bad(f"kdf {item['kdf']!r}", "allowed: scrypt")
    for key, low in (("n", 2), ("r", 1), ("p", 1)):
        v = item[key]
        if not isinstance(v, int) or isinstance(v, bool) or v < low or v > 2**20:
            raise bad(f"{key} = {v!r}", f"allowed: an integer in [{low}, 2^20]")
    if item["n"] & (item["n"] - 1):
        raise bad(f"n = {item['n']}", "allowed: a power of 2")
    try:
        salt, digest = bytes.fromhex(item["salt"]), bytes.fromhex(item["hash"])
    except (TypeError, ValueError):
        raise bad("salt or hash is not hex", "allowed: hex strings") from None
    if len(salt) < 16 or len(digest) != 32:
        raise bad("salt or hash has the wrong length", "allowed: salt >= 16 bytes, hash 32")
    if not isinstance(item["created"], str):
        raise bad(f"created = {item['created']!r}", "allowed: an ISO 8601 time")
    return TokenEntry(name, role, item["created"], salt, digest, item["n"], item["r"], item["p"])
