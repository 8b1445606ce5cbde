"""The OPC UA server of `pipebolt serve --opcua` (server/opcua/), end to end: a real serve (web
server + controller process) on loopback, asyncua's Client with Basic256Sha256 and a token's
name and the token as user name and password. Plus the pure parts (values, units)."""

from __future__ import annotations

import asyncio
import json
import math
import shutil
import stat
from pathlib import Path

import pytest
from asyncua import Client, ua
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256
from asyncua.ua.uaerrors import BadUserAccessDenied, UaStatusCodeError
from helpers import SERVE, Served, api_json, scratch, wait_for

from pipebolt.serve_cmd import free_port
from pipebolt.tokens_file import Role, TokensFile, make_entry
from server.opcua import model, units

ENGINEER = "opcua-engineer-token-0123"
OPERATOR = "opcua-operator-token-0123"
VIEWER = "opcua-viewer-token-01234"
NS = model.NAMESPACE_URI
SIGN_AND_ENCRYPT = ua.MessageSecurityMode.SignAndEncrypt


@pytest.fixture(scope="module")
def served():
    data = scratch()
    with TokensFile.in_dir(data).editing() as entries:
        entries.append(make_entry("op", Role.OPERATOR, OPERATOR))
        entries.append(make_entry("watcher", Role.VIEWER, VIEWER))
    port = free_port()
    s = Served(data, ENGINEER, template=SERVE + f" --opcua --opcua-port {port}", timeout=120)
    s.opcua_url = f"opc.tcp://127.0.0.1:{port}/pipebolt"
    s.data = data
    s.client_dir = data / "client-pki"
    try:
        yield s
    finally:
        s.close()
        shutil.rmtree(data, ignore_errors=True)


async def connect(
    served, user: str | None, password: str | None, mode: ua.MessageSecurityMode | None = None
) -> Client:
    """A connected client: Basic256Sha256 in `mode` (default SignAndEncrypt; None_: no
    security), logged in as user/password (None: anonymous)."""
    c = Client(served.opcua_url, timeout=15)
    c.application_uri = "urn:pipebolt:test-client"
    mode = SIGN_AND_ENCRYPT if mode is None else mode
    if mode != ua.MessageSecurityMode.None_:
        cert, key = await c.setup_self_signed_certificate(
            served.client_dir / "key.pem", served.client_dir / "cert.der"
        )
        await c.set_security(SecurityPolicyBasic256Sha256, str(cert), str(key), mode=mode)
    if user is not None:
        c.set_user(user)
        c.set_password(password)
    await c.connect()
    return c


def node(c: Client, ns: int, path: str):
    return c.get_node(ua.NodeId(f"{model.ROOT}.{path.replace('/', '.')}", ns))


async def call(c: Client, method: str, *args) -> list:
    ns = await c.get_namespace_index(NS)
    root = c.get_node(ua.NodeId(model.ROOT, ns))
    return await root.call_method(ua.QualifiedName(method, ns), *args)


def run(coro):
    return asyncio.run(coro)


def rest_status(served) -> dict:
    code, body = api_json("GET", served.api + "/status", ENGINEER)
    assert code == 200, body
    return body


# ---- end to end ---------------------------------------------------------------------------------
def test_reads_the_variables_with_units(served):
    async def go():
        c = await connect(served, "engineer", ENGINEER)
        try:
            ns = await c.get_namespace_index(NS)

            async def read(path):
                return await node(c, ns, path).read_value()

            await asyncio.sleep(1.5)  # a status poll (reason, loop counters) has come in
            assert await read("Status/ControllerConnected") is True
            assert await read("Status/State") == rest_status(served)["state"]
            q = await read("Joints/Positions")
            assert len(q) == 6 and all(math.isfinite(v) for v in q)
            assert len(await read("Wrench/Force")) == 3
            assert await read("Loop/Rate") > 100.0
            assert await read("Loop/Cycles") > 0
            assert await read("Loop/Period") == pytest.approx(1e-3)
            force = node(c, ns, "Wrench/Force")
            assert (await force.read_type_definition()) == ua.NodeId(ua.ObjectIds.AnalogUnitType)
            eu = await (await force.get_child("0:EngineeringUnits")).read_value()
            assert eu.UnitId == units.unit_id("NEW") and eu.DisplayName.Text == "N"
            torque = await node(c, ns, "Wrench/Torque").get_child("0:EngineeringUnits")
            torque_eu = await torque.read_value()
            assert torque_eu.DisplayName.Text == "N·m"
            desc = await node(c, ns, "Status/RunId").read_description()
            assert "run" in desc.Text
        finally:
            await c.disconnect()

    run(go())


def test_operator_starts_and_stops_a_run(served):
    async def go():
        c = await connect(served, "op", OPERATOR)
        try:
            if rest_status(served)["state"] not in ("idle",):
                await call(c, "Reset")
            message, run_id, reply = await call(c, "Start")
            assert run_id >= 1, (message, reply)
            assert json.loads(reply)["run_id"] == run_id
            assert rest_status(served)["state"] in ("calibrating", "running")
            ns = await c.get_namespace_index(NS)
            await asyncio.sleep(0.5)  # the variables follow at 10 Hz
            assert await node(c, ns, "Status/RunId").read_value() == run_id
            message, _, reply = await call(c, "Stop")
            assert json.loads(reply)["applied"] is True, reply
            assert wait_for(lambda: rest_status(served)["state"] == "stopped", 10)
            assert "Stop by op: Good" in await node(c, ns, "Status/LastCommand").read_value()
        finally:
            await c.disconnect()

    run(go())


def test_viewer_cannot_start_but_can_stop(served):
    async def go():
        c = await connect(served, "watcher", VIEWER)
        try:
            with pytest.raises(BadUserAccessDenied):
                await call(c, "Start")
            with pytest.raises(BadUserAccessDenied):
                await call(c, "StartSimulated", ua.Variant(3, ua.VariantType.UInt32))
            message, _, reply = await call(c, "Stop")
            assert json.loads(reply)["applied"] is True, (message, reply)
            ns = await c.get_namespace_index(NS)
            last = await node(c, ns, "Status/LastCommand").read_value()
            assert last.startswith("Stop by watcher: Good")
            with pytest.raises(BadUserAccessDenied):  # nothing is writable, whatever the role
                await node(c, ns, "Status/State").write_value("idle")
        finally:
            await c.disconnect()

    run(go())
    assert rest_status(served)["state"] != "calibrating"


def test_start_refused_by_an_interlock_is_bad_invalid_state(served):
    async def go():
        c = await connect(served, "op", OPERATOR)
        try:
            await call(c, "Reset")
            _, run_id, _ = await call(c, "StartSimulated", ua.Variant(3, ua.VariantType.UInt32))
            assert run_id >= 1 and rest_status(served)["run_id"] == run_id
            with pytest.raises(UaStatusCodeError) as err:  # a run is in progress: 409 in REST
                await call(c, "Start")
            assert err.value.code == ua.StatusCodes.BadInvalidState
            await call(c, "Stop")
        finally:
            await c.disconnect()

    run(go())


def test_wrong_password_cannot_connect(served):
    with pytest.raises(BadUserAccessDenied):
        run(connect(served, "engineer", "not-the-token-at-all"))
    with pytest.raises(BadUserAccessDenied):  # a valid token under another token's name
        run(connect(served, "engineer", VIEWER))


def test_anonymous_cannot_connect_by_default(served):
    with pytest.raises(UaStatusCodeError) as err:
        run(connect(served, None, None))
    assert err.value.code in (
        ua.StatusCodes.BadIdentityTokenRejected,
        ua.StatusCodes.BadUserAccessDenied,
    )


def test_no_security_channel_cannot_carry_a_session(served):
    """Even with the right token: no password in clear, no unsigned command."""
    with pytest.raises((UaStatusCodeError, ua.UaError)):
        run(connect(served, "engineer", ENGINEER, ua.MessageSecurityMode.None_))


def test_sign_only_works_too(served):
    async def go():
        c = await connect(served, "watcher", VIEWER, ua.MessageSecurityMode.Sign)
        try:
            ns = await c.get_namespace_index(NS)
            assert await node(c, ns, "Status/ControllerConnected").read_value() is True
        finally:
            await c.disconnect()

    run(go())


def test_audit_has_the_opcua_calls(served):
    run(_viewer_start(served))  # at least one refusal of its own, whatever ran before
    code, page = api_json("GET", served.api + "/audit?limit=1000", ENGINEER)
    assert code == 200, page
    rows = [e for e in page["entries"] if e["route"].startswith("opcua:")]
    got = {(e["route"], e["who"], e["status"]) for e in rows}
    assert ("opcua:Start", "op", 200) in got
    assert ("opcua:Stop", "op", 200) in got
    assert ("opcua:Start", "watcher", 403) in got
    assert ("opcua:Stop", "watcher", 200) in got
    denied = next(e for e in rows if e["who"] == "watcher" and e["status"] == 403)
    assert "BadUserAccessDenied" in denied["detail"] and "operator" in denied["detail"]
    assert denied["client"] == "127.0.0.1" and denied["role"] == "viewer"


async def _viewer_start(served) -> None:
    c = await connect(served, "watcher", VIEWER)
    try:
        with pytest.raises(BadUserAccessDenied):
            await call(c, "Start")
    finally:
        await c.disconnect()


def test_certificate_made_once_and_key_private(served):
    folder = Path(served.data) / "opcua"
    cert, key = folder / "server-cert.der", folder / "server-key.pem"
    assert cert.is_file() and key.is_file()
    assert stat.S_IMODE(key.stat().st_mode) == 0o600


# ---- pure parts ---------------------------------------------------------------------------------
def test_values_map_telemetry_and_status():
    t = {"state": "running", "phase": "search", "run_id": 7, "q": [0.1] * 6, "t": 2.5,
         "wrench": [1, 2, 3, 4, 5, 6], "wrench_desired": [0, 0, -20, 0, 0, 0], "turns": 1.5,
         "loop": {"rate_hz": 999.0, "overrun_fraction": 0.001}}  # fmt: skip
    s = {"reason": "no hole", "backend": "sim", "loop": {"cycles": 10, "p99_cycle_us": 250.0}}
    v = model.values(t, s)
    assert v["Status/State"] == "running" and v["Status/RunId"] == 7
    assert v["Wrench/Force"] == [1.0, 2.0, 3.0] and v["Wrench/Torque"] == [4.0, 5.0, 6.0]
    assert v["Wrench/DesiredForce"] == [0.0, 0.0, -20.0]
    assert v["Loop/P99CycleTime"] == pytest.approx(250e-6)
    assert v["Status/Reason"] == "no hole" and v["Loop/Cycles"] == 10
    empty = model.values(None, None)
    assert empty["Status/RunId"] == -1 and empty["Status/Result"] == ""
    assert all(math.isnan(x) for x in empty["Wrench/Force"])
    assert model.values({"turns": "x"}, {})["Task/Turns"] == 0.0  # malformed: initial value


def test_unit_ids_are_unece_codes():
    assert units.unit_id("NEW") == 0x4E4557
    assert units.NEWTON_METRE.UnitId == 0x4E55
    with pytest.raises(ValueError, match="1 to 3 ASCII"):
        units.unit_id("ABCD")


# ---- the server alone: no controller behind it --------------------------------------------------
@pytest.fixture(scope="module")
def lone(tmp_path_factory):
    """OpcUaServer with anonymous viewers allowed and no controller at its link URL (a port
    nothing listens on): the real server, credentials and audit log."""
    from pipebolt.serve_cmd import free_port as port_of
    from server.audit import AuditLog
    from server.credentials import Credentials
    from server.opcua import OpcUaSettings
    from server.opcua.server import OpcUaServer

    data = tmp_path_factory.mktemp("opcua-lone")
    port = port_of()
    audit = AuditLog(data / "runs.sqlite")
    server = OpcUaServer(
        OpcUaSettings(port=port, anonymous_viewer=True),
        data,
        credentials=Credentials(None, ENGINEER),
        audit=audit,
        link_url=f"ws://127.0.0.1:{port_of()}",
    )
    server.start()

    class Lone:
        opcua_url = server.endpoint
        client_dir = data / "client-pki"

    Lone.audit = audit
    try:
        yield Lone
    finally:
        server.stop()
        audit.close()


def test_anonymous_viewer_reads_but_calls_nothing(lone):
    async def go():
        c = await connect(lone, None, None)
        try:
            ns = await c.get_namespace_index(NS)
            assert await node(c, ns, "Status/ControllerConnected").read_value() is False
            with pytest.raises(BadUserAccessDenied):
                await call(c, "Stop")
        finally:
            await c.disconnect()

    run(go())
    lone.audit.flush()
    rows = [e for e in lone.audit.entries() if e["route"] == "opcua:Stop"]
    assert rows and rows[0]["who"] == "-" and rows[0]["status"] == 401


def test_controller_unreachable_is_bad_no_communication(lone):
    async def go():
        c = await connect(lone, "engineer", ENGINEER)
        try:
            ns = await c.get_namespace_index(NS)
            dv = await node(c, ns, "Status/State").read_data_value(raise_on_bad_status=False)
            assert dv.StatusCode.value == ua.StatusCodes.UncertainLastUsableValue
            with pytest.raises(UaStatusCodeError) as err:
                await call(c, "Stop")
            assert err.value.code == ua.StatusCodes.BadNoCommunication
            last = await node(c, ns, "Status/LastCommand").read_value()
            assert "controller unreachable" in last
        finally:
            await c.disconnect()

    run(go())
    lone.audit.flush()
    stops = [
        e for e in lone.audit.entries() if e["route"] == "opcua:Stop" and e["who"] == "engineer"
    ]
    assert stops and stops[0]["status"] == 503 and "BadNoCommunication" in stops[0]["detail"]


def test_trust_dir_lets_only_its_clients_in(tmp_path):
    """--opcua-trust-dir: the client whose certificate is in the folder opens a session, a
    client with another certificate gets BadCertificateUntrusted (with a right token)."""
    from pipebolt.serve_cmd import free_port as port_of
    from server.credentials import Credentials
    from server.opcua import OpcUaSettings
    from server.opcua.server import OpcUaServer

    class Audit:  # nothing is called here; the audit log is tested above
        def record(self, **entry):
            raise AssertionError(entry)

    trusted, port = tmp_path / "trusted", port_of()

    class Side:
        opcua_url = f"opc.tcp://127.0.0.1:{port}/pipebolt"

    good, bad = type("Good", (Side,), {}), type("Bad", (Side,), {})
    good.client_dir, bad.client_dir = tmp_path / "good", tmp_path / "bad"

    async def make_certs():
        for side in (good, bad):
            c = Client(side.opcua_url)
            c.application_uri = "urn:pipebolt:test-client"
            d = side.client_dir
            await c.setup_self_signed_certificate(d / "key.pem", d / "cert.der")

    run(make_certs())
    trusted.mkdir()
    shutil.copy(good.client_dir / "cert.der", trusted / "scada.der")
    server = OpcUaServer(
        OpcUaSettings(port=port, trusted_clients=trusted),
        tmp_path,
        credentials=Credentials(None, ENGINEER),
        audit=Audit(),
        link_url=f"ws://127.0.0.1:{port_of()}",
    )
    server.start()
    try:

        async def session(side) -> None:
            c = await connect(side, "engineer", ENGINEER)
            await c.disconnect()

        run(session(good))
        with pytest.raises(UaStatusCodeError) as err:
            run(session(bad))
        assert err.value.code == ua.StatusCodes.BadCertificateUntrusted
    finally:
        server.stop()
