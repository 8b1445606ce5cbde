"""GET /status: the controller's state, phase, result, backend, loop statistics, last fault."""

from __future__ import annotations

from fastapi import APIRouter

from server.deps import CommandsDep, Readable, responses
from server.schemas import Status

router = APIRouter(tags=["status"], dependencies=Readable)


@router.get(
    "/status",
    summary="Controller state",
    response_model=Status,
    responses=responses(401, 503),
)
async def get_status(commands: CommandsDep) -> Status:
    """State (idle, calibrating, running, stopping, stopped, fault), assembly phase, result of
    the last run, backend, control-loop statistics and the last fault with its reason.
    503 when the controller cannot be reached."""
    return Status.model_validate(await commands.status())
