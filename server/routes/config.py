"""GET /config: what the browser dashboard needs to find the rest."""

from __future__ import annotations

from fastapi import APIRouter

from server.auth import Viewer
from server.deps import SettingsDep, responses
from server.schemas import ApiConfig, axes, gain_bounds
from server.settings import API_VERSION

router = APIRouter(tags=["config"], dependencies=Viewer)


@router.get(
    "/config",
    summary="Dashboard configuration",
    response_model=ApiConfig,
    responses=responses(401),
)
async def get_config(settings: SettingsDep) -> ApiConfig:
    """Port of the viser 3D view, default telemetry rate, API version, the axis names and the
    bounds of every gain (the dashboard builds its gains editor from them)."""
    return ApiConfig(
        viser_port=settings.viser_port,
        telemetry_rate_hz=settings.telemetry_rate_hz,
        api_version=API_VERSION,
        axes=axes(),
        gain_bounds=gain_bounds(),
    )
