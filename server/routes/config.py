"""GET /config: what the browser dashboard needs to find the rest."""

from __future__ import annotations

from fastapi import APIRouter

from server.deps import SettingsDep
from server.schemas import ApiConfig
from server.settings import API_VERSION

router = APIRouter(tags=["config"])


@router.get("/config", summary="Dashboard configuration", response_model=ApiConfig)
async def get_config(settings: SettingsDep) -> ApiConfig:
    """Port of the viser 3D view, default telemetry rate and API version. Always open."""
    return ApiConfig(
        viser_port=settings.viser_port,
        telemetry_rate_hz=settings.telemetry_rate_hz,
        api_version=API_VERSION,
    )
