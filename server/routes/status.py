"""GET /status: the controller's state, phase, result, backend, loop statistics, last fault."""

from __future__ import annotations

from fastapi import APIRouter, Request

from server.auth import Viewer
from server.deps import CommandsDep, responses
from server.schemas import AuditHealth, Status, ViewHealth

router = APIRouter(tags=["status"], dependencies=Viewer)


@router.get(
    "/status",
    summary="Controller state",
    response_model=Status,
    responses=responses(401, 503),
)
async def get_status(request: Request, commands: CommandsDep) -> Status:
    """State (idle, calibrating, running, stopping, stopped, fault), assembly phase, result of
    the last run, backend, control-loop statistics and the last fault with its reason.
    503 when the controller cannot be reached. The controller's part may be up to 0.1 s old
    (one reply serves all the reads of that time), never older than a command sent since.
    `audit`, `credentials_problem` and `view` are the server's own: whether the audit log is
    being written, a tokens.json gone bad, and the 3D view's process."""
    body = Status.model_validate(await commands.status())
    body.audit = AuditHealth(**request.app.state.audit.health())
    body.credentials_problem = request.app.state.credentials.problem
    health = getattr(getattr(request.app.state, "view", None), "health", None)
    if health is not None:
        body.view = ViewHealth(**health())
    return body
