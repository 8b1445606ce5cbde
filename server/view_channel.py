"""The view channel: the web server and its 3D view's process talk over a Unix socket pair.

One JSON object per line (UTF-8, ``\\n``-terminated), each with ``t``, its kind:

  server -> view
    hello   {secret: hex, timeout_s}   first line: the tickets' secret (server/view_clients.py)
                                       and how long a panel command may take [s]
    tel     {m: telemetry}             every telemetry message (the newest only, if the view
                                       reads slower than they come)
    camera  {id, key, preset}          pick a camera preset for the embedded views of page key
    reply   {id, ok, message}          the answer to a view's command
    stop    {}                         stop the view and exit
  view -> server
    ready   {port}                     viser listens on 127.0.0.1:port
    command {id, name, ticket}         a panel button (server/view_commands.py); ticket: the
                                       clicking browser's signed ticket, checked by the server
                                       ("local": a browser on viser's loopback port itself)
    reply   {id, clients}              the answer to camera: how many views took it
    error   {message}                  the view could not start

The server end never blocks its event loop on the channel: it awaits the socket (asyncio
streams). Closing the socket (either process gone) ends the other side's reading.
"""

from __future__ import annotations

import json
from typing import Any

MAX_LINE = 4 * 1024 * 1024  # bytes: a line longer than this is a broken peer


def encode(message: dict[str, Any]) -> bytes:
    return json.dumps(message, separators=(",", ":")).encode() + b"\n"


def telemetry_line(telemetry_json: str) -> bytes:
    """A `tel` line around telemetry already serialised (TelemetryHub.latest_json)."""
    return b'{"t":"tel","m":' + telemetry_json.encode() + b"}\n"


def decode(line: bytes) -> dict[str, Any]:
    """One line -> its message; ValueError if it is not a JSON object with a string ``t``."""
    message = json.loads(line)
    if not isinstance(message, dict) or not isinstance(message.get("t"), str):
        raise ValueError(f"view channel: not a message: {line[:80]!r}")
    return message
