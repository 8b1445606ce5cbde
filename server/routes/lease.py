"""POST /heartbeat and /resume: the operator-link watchdog (docs/link-protocol.md).

A client renews the lease with any authenticated request; /heartbeat is for one that has
nothing else to send. /resume continues a run paused by a lost link (on_link_loss = hold)."""

from __future__ import annotations

from fastapi import APIRouter, Response, status

from server.auth import AnyRole, Operator
from server.deps import CommandsDep, responses
from server.schemas import Accepted

router = APIRouter(tags=["link"])


@router.post(
    "/heartbeat",
    summary="Renew the operator-link lease",
    status_code=status.HTTP_204_NO_CONTENT,
    dependencies=AnyRole,
    responses=responses(401),
)
async def heartbeat() -> Response:
    """Any role. The authentication itself renews the lease; nothing else happens (the
    controller is not asked, so this answers while it is down). The lease's state is in
    GET /status (`lease`)."""
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post(
    "/resume",
    summary="Resume a run paused by a lost operator link",
    response_model=Accepted,
    dependencies=Operator,
    responses=responses(401, 403, 409, 503),
)
async def resume(commands: CommandsDep) -> Accepted:
    """Continue the paused run where it stopped (state paused -> calibrating or running).
    409 unless paused. Stop ends a paused run instead."""
    return Accepted(command="resume", data=await commands.resume())
