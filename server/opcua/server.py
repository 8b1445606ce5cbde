"""The OPC UA server of `pipebolt serve --opcua`: asyncua on an event loop and thread of its
own in the web server's process, so that its cryptography and its clients never hold up the
REST API's loop, with its own link to the controller (pipebolt.link.LinkClient, as the web
server's): the telemetry at `update_hz`, the status every `status_period_s`, and the commands
(server.commands.Commands, server/opcua/methods.py), so a Stop goes from the OPC UA request to
the controller without waiting for another thread's loop (bench/bench_opcua.py).

Security: Basic256Sha256 Sign and SignAndEncrypt only (no NoSecurity endpoint; a session on
the insecure discovery channel is refused), the certificate of server/opcua/certs.py, users
of server/opcua/users.py. docs/opcua.md.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from asyncua import Server, ua
from asyncua.crypto.truststore import TrustStore
from asyncua.crypto.validator import CertificateValidator, CertificateValidatorOptions

from pipebolt.link import LinkClient
from server.commands import Commands
from server.opcua import model
from server.opcua.certs import application_uri, ensure_certificate
from server.opcua.methods import MethodHandlers
from server.opcua.nodes import build
from server.opcua.settings import OpcUaSettings
from server.opcua.users import CallerRuleset, TokenUserManager

log = logging.getLogger("pipebolt.opcua")
POLICIES = [
    ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt,
    ua.SecurityPolicyType.Basic256Sha256_Sign,
]
STALE_S = 2.0  # no new telemetry for this long: the values are marked Uncertain
VTYPES = {v.path: v.vtype for v in model.VARIABLES}


class OpcUaServer:
    """start() blocks until the server listens (raises what kept it from starting); stop()
    closes every session and joins the thread."""

    def __init__(
        self,
        settings: OpcUaSettings,
        data_dir: Path,
        *,
        credentials: Any,
        audit: Any,
        link_url: str,
        timeout_s: float = 5.0,
        stop_timeout_s: float = 1.0,
        renew: Any = None,
    ) -> None:
        """credentials, audit: the web server's (thread-safe); link_url: the controller's;
        timeout_s / stop_timeout_s: reply deadlines of the commands [s]; renew(identity): the
        operator-link lease hook (server.lease.LeaseForwarder, thread-safe)."""
        self.settings, self.data_dir = settings, Path(data_dir)
        self.credentials, self.audit, self.renew = credentials, audit, renew
        self.link = LinkClient(link_url)
        self.commands = Commands(self.link, timeout_s, stop_timeout_s)
        self.last_command = ""
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._thread_main, name="opcua", daemon=True)

    @property
    def endpoint(self) -> str:
        return self.settings.endpoint

    def start(self, timeout: float = 60.0) -> None:
        self._thread.start()
        if not self._ready.wait(timeout):
            raise TimeoutError(f"the OPC UA server did not start within {timeout:g} s")
        if self._error is not None:
            raise self._error

    def stop(self, timeout: float = 10.0) -> None:
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None:
            with contextlib.suppress(RuntimeError):  # already closed
                loop.call_soon_threadsafe(stop.set)
        if self._thread.is_alive():
            self._thread.join(timeout)

    # ---- the thread ----------------------------------------------------------------------
    def _thread_main(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # reported by start() when it happens before ready
            if not self._ready.is_set():
                self._error = exc
            else:
                log.exception("the OPC UA server stopped")
        finally:
            self._ready.set()

    async def _main(self) -> None:
        self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
        await self.link.start()  # connects in the background, and again after a drop
        server = await self._make_server()
        await server.start()
        log.info("OPC UA server on %s", self.endpoint)
        self._ready.set()
        updater = asyncio.create_task(self._update_loop(server))
        updater.add_done_callback(_report)
        try:
            await self._stop.wait()
        finally:
            updater.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await updater
            await server.stop()
            await self.link.close()

    async def _make_server(self) -> Server:
        users = TokenUserManager(self.credentials, self.settings.anonymous_viewer)
        server = Server(user_manager=users)
        await server.init()
        server.set_endpoint(self.endpoint)
        server.set_server_name("pipebolt")
        await server.set_application_uri(application_uri())
        server.product_uri = "urn:pipebolt"
        server.manufacturer_name = "pipebolt"
        cert, key = await asyncio.to_thread(
            ensure_certificate, self.data_dir / "opcua", self.settings.host
        )
        await server.load_certificate(str(cert))
        await server.load_private_key(str(key))
        server.set_security_policy(POLICIES, permission_ruleset=CallerRuleset(self.renew))
        if self.settings.trusted_clients is not None:
            server.set_certificate_validator(await _trust_list(self.settings.trusted_clients))
        tokens: list[type] = [ua.UserNameIdentityToken]
        if self.settings.anonymous_viewer:
            tokens.append(ua.AnonymousIdentityToken)
        server.set_identity_tokens(tokens)
        handlers = MethodHandlers(self.commands, self.audit, self._on_result)
        self._ns, self._ids = await build(server, handlers.methods())
        self._server, self._writes = server, set()
        return server

    def _on_result(self, text: str) -> None:
        """Status/LastCommand at once (not at the next update), on the OPC UA loop."""
        self.last_command = text
        server = getattr(self, "_server", None)
        if server is not None:
            dv = ua.DataValue(ua.Variant(text, ua.VariantType.String))
            task = asyncio.ensure_future(
                server.write_attribute_value(self._ids["Status/LastCommand"], dv)
            )
            self._writes.add(task)
            task.add_done_callback(self._writes.discard)

    # ---- the values ----------------------------------------------------------------------
    async def _update_loop(self, server: Server) -> None:
        period = 1.0 / self.settings.update_hz
        status: dict = {}
        polling: asyncio.Task | None = None
        status_at = -math.inf
        written: dict[str, Any] = {}
        seen, seen_at, was_connected = None, time.monotonic(), False
        while True:
            now = time.monotonic()
            connected = self.link.connected
            if connected and not was_connected:  # this link needs telemetry at our rate only
                task = asyncio.ensure_future(self._ask_rate())
                self._writes.add(task)
                task.add_done_callback(self._writes.discard)
            was_connected = connected
            if polling is not None and polling.done():
                status, polling = polling.result() or status, None
            if polling is None and now - status_at >= self.settings.status_period_s:
                polling, status_at = asyncio.create_task(self._poll_status()), now
            telemetry = self.link.latest_telemetry
            seq = telemetry.get("seq") if telemetry else None
            if seq != seen:
                seen, seen_at = seq, now
            fresh = connected and telemetry is not None and now - seen_at < STALE_S
            values = model.values(telemetry, status)
            values["Status/ControllerConnected"] = connected
            values["Status/LastCommand"] = self.last_command
            for path, value in values.items():
                quality = ua.StatusCodes.Good
                if not fresh and path != "Status/ControllerConnected":
                    quality = ua.StatusCodes.UncertainLastUsableValue
                key = repr((value, quality))
                if written.get(path) == key:
                    continue
                written[path] = key
                dv = ua.DataValue(
                    ua.Variant(value, VTYPES[path]),
                    StatusCode=ua.StatusCode(quality),
                    SourceTimestamp=datetime.now(UTC),
                )
                await server.write_attribute_value(self._ids[path], dv)
            await asyncio.sleep(period)

    async def _ask_rate(self) -> None:
        with contextlib.suppress(Exception):  # an old controller: the default rate then
            await self.commands.call("telemetry_rate", {"hz": max(1.0, self.settings.update_hz)})

    async def _poll_status(self) -> dict:
        """The controller's status ({} when unreachable: the last known values stay)."""
        try:
            return await self.commands.status()
        except Exception:
            return {}


async def _trust_list(folder: Path) -> CertificateValidator:
    """A validator that lets only the client certificates in `folder` open a session."""
    if not folder.is_dir():
        raise FileNotFoundError(f"--opcua-trust-dir {folder}: not a folder")
    store = TrustStore([folder], [])
    await store.load()
    options = (
        CertificateValidatorOptions.TRUSTED_VALIDATION | CertificateValidatorOptions.PEER_CLIENT
    )
    return CertificateValidator(options & ~CertificateValidatorOptions.REVOKED, store)


def _report(task: asyncio.Task) -> None:
    """The value updates must not die in silence."""
    if not task.cancelled() and task.exception() is not None:
        log.error("OPC UA value updates stopped: %r", task.exception())
