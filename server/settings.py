"""Server configuration (pydantic-settings): environment variables PIPEBOLT_*, then defaults.

Tokens: the named ones of `<data_dir>/tokens.json` (`pipebolt token add`), each with a role, and
`PIPEBOLT_TOKEN`, an engineer token named "engineer". Without either, `with_token()` generates
a random PIPEBOLT_TOKEN and the server prints it at start. Reads (status, runs, telemetry, the
3D view) need at least a viewer token unless `protect_reads` is turned off for a trusted
network (PIPEBOLT_PROTECT_READS=false).
"""

from __future__ import annotations

import secrets
from pathlib import Path

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

API_VERSION = "1"
MAX_TELEMETRY_RATE_HZ = 60.0


class ServerSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="PIPEBOLT_", extra="ignore", frozen=True)

    token: SecretStr | None = Field(
        None, min_length=8, description="the engineer token (named 'engineer'), besides tokens.json"
    )
    protect_reads: bool = Field(
        True,
        description="reads (GET, telemetry, 3D view) need a viewer token; false: open to anyone "
        "who reaches the port (a trusted network only)",
    )
    open_metrics: bool = Field(
        False,
        description="GET /metrics without a token (a Prometheus on a trusted network); "
        "otherwise it needs a viewer token, as the other reads",
    )
    link_url: str = Field(
        "ws://127.0.0.1:8766", description="websocket URL of the controller process"
    )
    data_dir: Path = Field(
        Path("var"), description="folder with runs.sqlite (serve's --data-dir default)"
    )
    viser_port: int = Field(8080, ge=0, le=65535, description="port of the viser 3D view")
    telemetry_rate_hz: float = Field(
        30.0,
        gt=0,
        le=MAX_TELEMETRY_RATE_HZ,
        description="default telemetry websocket rate [Hz]; clients may ask up to 60 Hz",
    )
    client_budget_bytes_per_s: int = Field(
        100_000, gt=0, description="per-client telemetry byte budget [B/s]; rate drops to fit"
    )
    request_timeout_s: float = Field(5.0, gt=0, description="wait for a controller reply [s]")
    stop_timeout_s: float = Field(1.0, gt=0, description="wait for the reply to stop [s]")
    reconnect_s: float = Field(0.5, gt=0, description="retry the controller link every [s]")

    @property
    def runs_db(self) -> Path:
        return self.data_dir / "runs.sqlite"

    @property
    def tokens_file(self) -> Path:
        return self.data_dir / "tokens.json"

    def with_token(self) -> tuple[ServerSettings, bool]:
        """These settings with a token; the flag says whether it was generated now."""
        if self.token is not None and self.token.get_secret_value():
            return self, False
        return self.model_copy(update={"token": SecretStr(secrets.token_urlsafe(24))}), True
