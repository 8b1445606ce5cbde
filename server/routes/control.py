"""POST /start, /stop, /calibrate, /reset: the commands that move the arm."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body

from server.auth import AnyRole, Operator
from server.deps import CommandsDep, responses
from server.schemas import Accepted

router = APIRouter(tags=["control"])


@router.post(
    "/start",
    summary="Start an assembly run",
    response_model=Accepted,
    dependencies=Operator,
    responses=responses(400, 401, 403, 409, 503),
)
async def start(
    commands: CommandsDep,
    args: Annotated[
        dict[str, Any] | None,
        Body(
            description="optional, simulator only (the controller validates them): seed, "
            "hole_offset_mm [x, y], tilt_deg, fault; any of them on a hardware backend is a 422",
        ),
    ] = None,
) -> Accepted:
    """Start screwing in one bolt. 409 while running, calibrating or in fault (reset first);
    422 for a start argument the controller refuses (unknown, invalid, or sim-only on hardware)."""
    return Accepted(command="start", data=await commands.start(args))


@router.post(
    "/stop",
    summary="Stop now",
    response_model=Accepted,
    dependencies=AnyRole,
    responses=responses(401, 503),
)
async def stop(commands: CommandsDep) -> Accepted:
    """Forwarded at once, never queued behind other requests, and always accepted while the
    controller is reachable (when there is nothing to stop, `data.note` says so). Any valid
    token may stop, whatever its role; never an anonymous caller, even with reads open."""
    return stopped(await commands.stop())


def stopped(data: dict[str, Any]) -> Accepted:
    """The 200 answer of a stop (this route's and server/fast_stop.py's)."""
    return Accepted(command="stop", data=data)


@router.post(
    "/calibrate",
    summary="Identify the payload",
    response_model=Accepted,
    dependencies=Operator,
    responses=responses(401, 403, 409, 503),
)
async def calibrate(commands: CommandsDep) -> Accepted:
    """Move through the calibration poses and identify mass, centre of mass and sensor bias.
    409 unless idle or stopped."""
    return Accepted(command="calibrate", data=await commands.calibrate())


@router.post(
    "/reset",
    summary="Clear a fault",
    response_model=Accepted,
    dependencies=Operator,
    responses=responses(401, 403, 409, 503),
)
async def reset(commands: CommandsDep) -> Accepted:
    """Acknowledge a fault or a finished run and return to idle. 409 while running."""
    return Accepted(command="reset", data=await commands.reset())
