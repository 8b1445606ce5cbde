"""OPC UA server (asyncua) of `pipebolt serve --opcua`: docs/opcua.md.

settings.py   OpcUaSettings: host, port, anonymous viewer, update rate
model.py      the address space as data: variables, units, descriptions, their sources
units.py      EUInformation of the units (UNECE codes)
nodes.py      builds model.py's nodes and the methods in an asyncua Server
methods.py    Start, StartSimulated, Stop, Calibrate, Reset: roles, commands, audit
users.py      user name / password = token name / token; the caller of a method
certs.py      the self-signed server certificate in <data dir>/opcua/
server.py     OpcUaServer: the thread and loop, the security setup, the value updates
"""

from __future__ import annotations

from typing import Any

from server.opcua.settings import OpcUaSettings

__all__ = ["OpcUaSettings", "start_opcua", "stop_opcua"]


async def start_opcua(settings: OpcUaSettings, state: Any) -> Any:
    """Start the OPC UA server for the app whose state (app.state) has the server settings
    (link URL, timeouts, data dir), credentials, audit log and lease hook (server/app.py)."""
    import asyncio

    from server.opcua.server import OpcUaServer

    web = state.settings
    server = OpcUaServer(
        settings,
        web.data_dir,
        credentials=state.credentials,
        audit=state.audit,
        link_url=web.link_url,
        timeout_s=web.request_timeout_s,
        stop_timeout_s=web.stop_timeout_s,
        renew=getattr(state, "renew_lease", None),
    )
    await asyncio.to_thread(server.start)
    return server


async def stop_opcua(server: Any) -> None:
    if server is not None:
        import asyncio

        await asyncio.to_thread(server.stop)
