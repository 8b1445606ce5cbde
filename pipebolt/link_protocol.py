"""The link's messages (docs/link-protocol.md): the commands the controller answers, its
telemetry rates, and the replies: ok, or the failure's HTTP status and the field at fault."""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

COMMANDS = (
    "status",
    "start",
    "stop",
    "calibrate",
    "reset",
    "resume",
    "get_gains",
    "set_gains",
    "telemetry_rate",
    "telemetry",
)
RENEW = "renew"  # the operator-link lease: fire-and-forget, no id, no reply
DEFAULT_TELEMETRY_HZ = 50.0
MAX_TELEMETRY_HZ = 200.0
Message = dict[str, Any]


def reply(msg_id: Any, data: Any = None) -> Message:
    return {"id": msg_id, "ok": True, "status": 200, "error": "", "field": "", "data": data or {}}


def error_reply(msg_id: Any, exc: BaseException) -> Message:
    """The reply of a failed command: 409 Conflict, 422 bad argument, 500 anything else."""
    status = getattr(exc, "status", None)
    field = getattr(exc, "field", "") or ""
    if isinstance(exc, ValidationError):
        status = 422
        err = exc.errors()[0]
        field = ".".join(str(p) for p in err["loc"])
    elif status is None:
        status = 422 if isinstance(exc, ValueError | TypeError) else 500
    text = str(exc) or type(exc).__name__
    return {"id": msg_id, "ok": False, "status": status, "error": text, "field": field, "data": {}}
