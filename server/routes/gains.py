"""GET/PUT /gains: admittance gains, desired wrench and wrench filter cut-off."""

from __future__ import annotations

from fastapi import APIRouter

from server.auth import Engineer, Viewer
from server.deps import CommandsDep, responses
from server.schemas import Gains, GainsUpdate

router = APIRouter(tags=["gains"])


@router.get(
    "/gains",
    summary="Current gains",
    response_model=Gains,
    dependencies=Viewer,
    responses=responses(401, 503),
)
async def get_gains(commands: CommandsDep) -> Gains:
    """Mass, damping, stiffness and desired wrench (x, y, z, rx, ry, rz; SI) and the cut-off."""
    return Gains.model_validate(await commands.get_gains())


@router.put(
    "/gains",
    summary="Change some gains",
    response_model=Gains,
    dependencies=Engineer,
    responses={
        **responses(400, 401, 403, 503),
        422: {
            "description": "a value out of range, or gains the controller cannot run stably "
            "at its period; `loc` names the field, `msg` the allowed range. Nothing is applied."
        },
    },
)
async def put_gains(update: GainsUpdate, commands: CommandsDep) -> Gains:
    """Any subset of the fields; the rest keep their values. Each value must be within its
    field's bounds (this schema, or `gain_bounds` of GET /config). The controller then checks
    stability for its control period; it applies all of the change or none of it. Returns the
    gains now in use."""
    return Gains.model_validate(await commands.set_gains(update))
