"""WS /telemetry: the controller's telemetry, decimated per client, latest message only.

Each client names its rate with `?rate_hz=` (default from the settings, at most 60 Hz). The
sender keeps a schedule of one message per 1/rate_hz, so a 50 Hz link stream read at 30 Hz
really gives 30 Hz; a message that would go over the client's byte budget pushes the schedule
back by size/budget instead, which lowers the rate. When the client reads slowly it gets the
newest message when it is ready, never a backlog. Events are sent as they come.
The first message is `{"type": "stream", "rate_hz", "budget_bytes_per_s"}`.
Authentication (server.auth, Viewer): the Bearer header, `?token=` or the `pipebolt_token`
cookie; refused with close code 1008 before the handshake completes.

The operator-link lease: every frame an authenticated client sends renews it (any frame; the
dashboard sends `{"type": "heartbeat"}` every 250 ms). A client that only listens does not:
an open TCP connection survives a radio outage for minutes, so it proves nothing. A client
that must keep a run going sends something at least every link_timeout_s / 4.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from typing import Annotated

from fastapi import APIRouter, Query, WebSocket, WebSocketDisconnect

from server.auth import SCOPE_IDENTITY, Viewer
from server.deps import HubDep, SettingsDep
from server.hub import Reader, TelemetryHub
from server.lease import renew
from server.settings import MAX_TELEMETRY_RATE_HZ

router = APIRouter(tags=["telemetry"])


@router.websocket("/telemetry", dependencies=Viewer)
async def telemetry(
    ws: WebSocket,
    hub: HubDep,
    settings: SettingsDep,
    rate_hz: Annotated[float | None, Query(gt=0, le=MAX_TELEMETRY_RATE_HZ)] = None,
) -> None:
    authenticated = ws.scope.get(SCOPE_IDENTITY) is not None  # Viewer let it in
    rate = rate_hz or settings.telemetry_rate_hz
    budget = float(settings.client_budget_bytes_per_s)
    await ws.accept()
    reader = hub.add_reader()
    try:
        await ws.send_json({"type": "stream", "rate_hz": rate, "budget_bytes_per_s": budget})
        await _until_either(_pump(ws, hub, reader, rate, budget), _drain(ws, authenticated))
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        hub.remove_reader(reader)


async def _pump(ws: WebSocket, hub: TelemetryHub, reader: Reader, rate: float, budget: float):
    clock = asyncio.get_running_loop().time
    period = 1.0 / rate
    last_n = 0
    due = clock()  # the next telemetry message may go at this loop time
    while True:
        while reader.events:
            text = json.dumps(reader.events.popleft(), separators=(",", ":"))
            await ws.send_text(text)
            due += len(text) / budget  # events count against the budget too
        latest = hub.latest_json()
        now = clock()
        if latest is not None and latest[0] > last_n and now >= due:
            last_n, text = latest
            await ws.send_text(text)
            # stay on the schedule (no aliasing against the link's 50 Hz), but never bank
            # more than one step of lateness into a burst
            step = max(period, len(text) / budget)
            due = max(due, now - step) + step
            continue
        fresh = latest is not None and latest[0] > last_n
        await reader.wait(max(due - now, 0.0) if fresh else 1.0)


async def _drain(ws: WebSocket, authenticated: bool) -> None:
    """Read what the client sends: each frame of an authenticated client renews the lease;
    returns when it disconnects."""
    while True:
        message = await ws.receive()
        if message["type"] == "websocket.disconnect":
            return
        if authenticated:
            renew(ws.app.state, "token")


async def _until_either(*coros) -> None:
    tasks = [asyncio.ensure_future(c) for c in coros]
    done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    for t in pending:
        t.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await t
    for t in done:
        t.result()
