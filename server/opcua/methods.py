"""The OPC UA methods Start, StartSimulated, Stop, Calibrate, Reset: the REST API's commands.

Each one goes through the same `server.commands.Commands` as POST /api/v1/<command> (the
controller's interlocks answer the same 409s), needs the same role (stop: any authenticated
user; the others: operator, server/auth.py), and is written to the same audit table with
route `opcua:<Method>` and the HTTP status the REST route would have answered (200, 401, 403,
409, 422, 503, 500), the OPC UA status and the reason in `detail`.

The OPC UA server has its own controller link on its own loop (server/opcua/server.py): a
method awaits the command directly, without a hop to the web server's loop. Outputs of every method:
Message (text: the note or the refusal's reason), RunId (Int64, -1 when none) and Reply (the
controller's reply as JSON, with `opcua_call_monotonic`: CLOCK_MONOTONIC when the method began,
for bench/bench_opcua.py's stages). A refusal is a Bad status code, with the same outputs:
BadUserAccessDenied (anonymous, or a role too small), BadInvalidState (409: not in this state),
BadInvalidArgument (422), BadNoCommunication (503: controller unreachable), BadInternalError.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from asyncua import ua

from pipebolt.jsonsafe import json_safe
from pipebolt.tokens_file import Role
from server.auth import ForbiddenError
from server.commands import Commands, ControllerRefused, ControllerUnreachable
from server.opcua.nodes import Method, argument
from server.opcua.users import CALLER, peer

log = logging.getLogger("pipebolt.opcua")
S, I64, U32 = ua.VariantType.String, ua.VariantType.Int64, ua.VariantType.UInt32
OUTPUTS = (
    argument("Message", S, "what happened: the controller's note, or why it was refused"),
    argument("RunId", I64, "the run id (Start, StartSimulated); -1 when none"),
    argument("Reply", S, "the controller's reply data as JSON"),
)
REFUSED = {
    409: ua.StatusCodes.BadInvalidState,
    422: ua.StatusCodes.BadInvalidArgument,
}


@dataclass(frozen=True)
class Command:
    method: str  # the OPC UA method's browse name
    cmd: str  # the Commands coroutine: start | stop | calibrate | reset
    role: Role
    description: str
    inputs: tuple[ua.Argument, ...] = ()


COMMANDS = (
    Command(
        "Start",
        "start",
        Role.OPERATOR,
        "start an assembly run (operator role; refused while "
        "running, calibrating or in fault: Reset first)",
    ),
    Command(
        "StartSimulated",
        "start",
        Role.OPERATOR,
        "start a run of the simulator with this seed (operator role; refused on hardware)",
        (argument("Seed", U32, "the simulated cell's seed (hole, bias, noise)"),),
    ),
    Command(
        "Stop",
        "stop",
        Role.VIEWER,
        "hold the arm now, in any state (any authenticated "
        "user; never queued behind other commands)",
    ),
    Command(
        "Calibrate",
        "calibrate",
        Role.OPERATOR,
        "identify the payload: move through the "
        "calibration poses (operator role; idle or stopped only)",
    ),
    Command(
        "Reset",
        "reset",
        Role.OPERATOR,
        "acknowledge a fault or a finished run and return "
        "to idle (operator role; refused while running)",
    ),
)


@dataclass(frozen=True)
class Outcome:
    code: int  # ua.StatusCodes value
    http: int  # what the REST route would have answered (the audit's status)
    message: str
    data: dict[str, Any]


class MethodHandlers:
    """commands: Commands on the OPC UA server's own link (its loop); audit: the server's
    AuditLog; on_result(text): shows the last command (Status/LastCommand)."""

    def __init__(
        self,
        commands: Commands,
        audit: Any,
        on_result: Callable[[str], None] = lambda text: None,
    ) -> None:
        self.commands, self.audit, self.on_result = commands, audit, on_result

    def methods(self) -> list[Method]:
        return [
            Method(c.method, c.description, self._callback(c), c.inputs, OUTPUTS) for c in COMMANDS
        ]

    def _callback(self, command: Command) -> Callable:
        async def callback(parent: ua.NodeId, *inputs: Any) -> ua.CallMethodResult:
            return await self.call(command, inputs)

        return callback

    async def call(self, command: Command, inputs: tuple) -> ua.CallMethodResult:
        called = time.monotonic()
        user = CALLER.get()
        identity = getattr(user, "identity", None)
        args = _args(command, inputs)
        if identity is None:
            out = Outcome(
                ua.StatusCodes.BadUserAccessDenied,
                401,
                "an anonymous session may only read; log in with a token's name and the token",
                {},
            )
        elif identity.role < command.role:
            text = str(ForbiddenError(command.role, identity))
            out = Outcome(ua.StatusCodes.BadUserAccessDenied, 403, text, {})
        else:
            out = await self._run(command, args)
        who, role = (identity.name, identity.role.label) if identity else ("-", "-")
        self._audit(command, args, who, role, out)
        name = ua.StatusCode(out.code).name
        self.on_result(f"{command.method} by {who}: {name}: {out.message}")
        run_id = out.data.get("run_id") if command.cmd == "start" else None
        return ua.CallMethodResult(
            StatusCode=ua.StatusCode(out.code),
            OutputArguments=[
                ua.Variant(out.message, S),
                ua.Variant(-1 if run_id is None else int(run_id), I64),
                ua.Variant(json.dumps(json_safe({**out.data, "opcua_call_monotonic": called})), S),
            ],
        )

    async def _run(self, command: Command, args: dict | None) -> Outcome:
        method = getattr(self.commands, command.cmd)
        coro = method(args) if command.cmd == "start" else method()
        timeout = self.commands.stop_timeout_s if command.cmd == "stop" else self.commands.timeout_s
        try:
            data = await asyncio.wait_for(coro, timeout + 1.0)
        except ControllerUnreachable as exc:
            text = f"controller unreachable: {exc.reason}"
            return Outcome(ua.StatusCodes.BadNoCommunication, 503, text, {})
        except ControllerRefused as exc:
            code = REFUSED.get(exc.status, ua.StatusCodes.BadInternalError)
            text = f"{exc.field}: {exc.error}" if exc.field else exc.error
            return Outcome(code, exc.status, text, {})
        except TimeoutError:
            text = f"no reply within {timeout + 1.0:g} s"
            return Outcome(ua.StatusCodes.BadNoCommunication, 503, text, {})
        except Exception as exc:  # the OPC UA client gets a status, not a dropped call
            log.exception("OPC UA %s failed", command.method)
            return Outcome(ua.StatusCodes.BadInternalError, 500, f"{type(exc).__name__}: {exc}", {})
        data = data if isinstance(data, dict) else {}
        note = data.get("note") or f"{command.cmd} accepted"
        return Outcome(ua.StatusCodes.Good, 200, str(note), data)

    def _audit(self, command: Command, args: dict | None, who: str, role: str, out: Outcome):
        body = b"" if args is None else json.dumps(args, sort_keys=True).encode()
        detail = "" if out.http == 200 else f"{ua.StatusCode(out.code).name}: {out.message}"
        try:
            self.audit.record(
                who=who,
                role=role,
                client=peer(),
                route=f"opcua:{command.method}",
                body_sha256=hashlib.sha256(body).hexdigest(),
                status=out.http,
                detail=detail,
            )
        except Exception:  # never let the audit log break a command
            log.exception("audit record failed")


def _args(command: Command, inputs: tuple) -> dict | None:
    """The start arguments of the method's inputs (StartSimulated: the seed)."""
    if command.method == "StartSimulated" and inputs:
        return {"seed": int(getattr(inputs[0], "Value", inputs[0]))}
    return None
