"""The 3D view's panel buttons as controller commands: checked, run, audited, answered.

A click on the panel of a standalone 3D view (server/view_panel.py) is a mutating request like
a POST to the REST API, from the browser whose ticket (server/view_clients.py) the panel was
built for. `panel_command` runs it through the same guarded `Commands` as the REST API, with
the same role rule (stop from every role, the rest from operator up), renews the operator-link
lease for that token as any authenticated request does, and writes one audit entry, route
``PANEL <name>``, with the status a REST call would have answered:

  200 done · 403 role too small · 409/422/500 the controller refused (its status) ·
  503 controller unreachable · 504 no reply in time

The view calls it from its own process over the view channel (server/view_process.py), or, when
it runs inside the server (tests, bench/bench_view.py), through `ViewCommands` from viser's
threads.
"""

from __future__ import annotations

import asyncio
import hashlib
from typing import Any

from pipebolt.tokens_file import Role
from server.commands import Commands, ControllerRefused, ControllerUnreachable
from server.credentials import Identity
from server.lease import renew
from server.view_clients import LOCAL, Ticket

NAMES = ("start", "stop", "calibrate", "reset")
EMPTY_SHA256 = hashlib.sha256(b"").hexdigest()


async def panel_command(state: Any, name: str, ticket: Ticket) -> tuple[bool, str]:
    """Run panel command `name` for the browser of `ticket`; (ok, message). Never raises for a
    refusal; `state` is the app's state (commands, audit, renew_lease)."""
    commands: Commands = state.commands
    status, ok, message = 200, False, ""
    if name not in NAMES:
        status, message = 422, f"panel command {name!r}: allowed: {', '.join(NAMES)}"
    elif name != "stop" and ticket.role < Role.OPERATOR:
        status, message = 403, f"role {ticket.role.label} may only stop"
    else:
        renew(state, Identity(ticket.who, ticket.role))
        timeout = commands.stop_timeout_s if name == "stop" else commands.timeout_s
        try:
            data = await asyncio.wait_for(getattr(commands, name)(), timeout + 1.0)
            ok, message = True, str(data.get("note", "")) if isinstance(data, dict) else ""
        except ControllerUnreachable as exc:
            status, message = 503, f"controller unreachable: {exc.reason}"
        except ControllerRefused as exc:
            status, message = exc.status, exc.error
        except TimeoutError:
            status, message = 504, f"no reply within {timeout:g} s"
        except Exception as exc:  # the view shows it; the button must not die
            status, message = 500, f"{type(exc).__name__}: {exc}"
    audit = getattr(state, "audit", None)
    if audit is not None:
        audit.record(
            who=ticket.who, role=ticket.role.label, client=ticket.client or "-",
            route=f"PANEL {name}", body_sha256=EMPTY_SHA256, status=status,
            detail="" if ok else message,
        )  # fmt: skip
    return ok, message


class PanelButtons:
    """start/stop/calibrate/reset -> (ok, message), each `self._run(name)`: the shape of
    server.viser_view.Commands, for the panel's two ways to the server."""

    def _run(self, name: str) -> tuple[bool, str]:
        raise NotImplementedError

    def start(self) -> tuple[bool, str]:
        return self._run("start")

    def stop(self) -> tuple[bool, str]:
        return self._run("stop")

    def calibrate(self) -> tuple[bool, str]:
        return self._run("calibrate")

    def reset(self) -> tuple[bool, str]:
        return self._run("reset")


class ViewCommands(PanelButtons):
    """Panel commands for a view inside the server process: `for_client(ticket)` gives an
    object with start/stop/calibrate/reset, blocking, callable from viser's threads, each
    returning (ok, message) as server.viser_view.Commands expects; it never raises."""

    def __init__(self, state: Any, loop: asyncio.AbstractEventLoop, ticket: Ticket = LOCAL):
        self._state, self._loop, self._ticket = state, loop, ticket

    def for_client(self, ticket: Ticket) -> ViewCommands:
        return ViewCommands(self._state, self._loop, ticket)

    def _run(self, name: str) -> tuple[bool, str]:
        coro = panel_command(self._state, name, self._ticket)
        future = asyncio.run_coroutine_threadsafe(coro, self._loop)
        try:
            return future.result()  # panel_command bounds its own wait
        except Exception as exc:
            return False, f"{type(exc).__name__}: {exc}"
