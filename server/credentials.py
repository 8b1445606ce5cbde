"""The tokens the server accepts: tokens.json (pipebolt.tokens_file) and PIPEBOLT_TOKEN.

Verifying a presented token costs one scrypt per file entry, so the first success is cached:
the cache maps HMAC-SHA256(process key, token) -> identity. A lookup finds the presented token's
HMAC in that dict and confirms it with hmac.compare_digest: the dict's timing depends only on a
keyed hash the caller cannot compute (a random key per process), never on how much of a token
is right, and costs the same with 1 or 100 tokens. Wrong tokens are remembered the same way
(bounded), so a dashboard left with a revoked token does not pay the KDF on every poll.
The file is re-read when its (inode, mtime, size) changes, checked on each lookup (one stat),
so `pipebolt token revoke` takes effect on the next request. A file that
turns invalid while running keeps the last good set and reports the error (`problem`); at start
an invalid file is an error (TokensFileError).
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import secrets
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

from pipebolt.tokens_file import Role, TokenEntry, TokensFile, TokensFileError

log = logging.getLogger("pipebolt.server.auth")
ENV_TOKEN_NAME = "engineer"  # PIPEBOLT_TOKEN / serve --token
MAX_REMEMBERED_WRONG = 1024


@dataclass(frozen=True)
class Identity:
    """Who made a request: the token's name and its role."""

    name: str
    role: Role


class Credentials:
    def __init__(self, tokens_file: Path | None, env_token: str | None = None) -> None:
        """tokens_file: tokens.json (may not exist yet); env_token: the engineer token of
        PIPEBOLT_TOKEN / --token. Raises TokensFileError if the file is invalid now."""
        self._file = TokensFile(tokens_file) if tokens_file is not None else None
        self._key = secrets.token_bytes(32)
        self._lock = threading.Lock()
        # HMAC -> (that HMAC, identity): the stored HMAC is compared again in constant time
        self._env: dict[bytes, tuple[bytes, Identity]] = {}
        if env_token:
            mac = self._mac(env_token)
            self._env[mac] = (mac, Identity(ENV_TOKEN_NAME, Role.ENGINEER))
        self.problem: str | None = None
        self._signature: object = None
        self._entries: list[TokenEntry] = []
        self._verified: dict[bytes, tuple[bytes, Identity]] = {}
        self._wrong: OrderedDict[bytes, None] = OrderedDict()
        if self._file is not None:
            self._signature = self._file.signature()
            self._entries = self._file.load()

    @property
    def count(self) -> int:
        """Tokens accepted: the file's and the environment's."""
        return len(self._entries) + len(self._env)

    def _mac(self, token: str) -> bytes:
        return hmac.new(self._key, token.encode(), hashlib.sha256).digest()

    def lookup_cached(self, token: str) -> tuple[bool, Identity | None]:
        """(known, identity) without any KDF: known=False means `verify` must decide."""
        self._reload_if_changed()
        mac = self._mac(token)
        for cache in (self._env, self._verified):
            hit = cache.get(mac)
            if hit is not None and hmac.compare_digest(hit[0], mac):
                return True, hit[1]
        with self._lock:
            wrong = mac in self._wrong
        return wrong, None

    def verify(self, token: str) -> Identity | None:
        """The identity of a token, or None; pays the KDF for a token not seen before."""
        known, who = self.lookup_cached(token)
        if known:
            return who
        mac = self._mac(token)
        with self._lock:  # one KDF at a time: a flood of wrong tokens takes one core at most
            found = None
            for e in self._entries:  # a reload waits for this lock, so these stay current
                if e.matches(token):
                    found = Identity(e.name, e.role)
            if found is not None:
                self._verified[mac] = (mac, found)
            else:
                self._wrong[mac] = None
                while len(self._wrong) > MAX_REMEMBERED_WRONG:
                    self._wrong.popitem(last=False)
        return found

    def _reload_if_changed(self) -> None:
        if self._file is None:
            return
        signature = self._file.signature()
        if signature == self._signature:
            return
        with self._lock:
            if signature == self._signature:
                return
            try:
                entries = self._file.load()
            except TokensFileError as exc:
                if self.problem != str(exc):
                    log.error("%s (keeping the %d tokens loaded before)", exc, len(self._entries))
                self.problem = str(exc)
                self._signature = signature
                return
            self._signature, self._entries, self.problem = signature, entries, None
            self._verified, self._wrong = {}, OrderedDict()  # revoked ones must verify again
            log.info("credentials reloaded from %s: %d tokens", self._file.path, len(entries))
