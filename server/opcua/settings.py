"""Options of the OPC UA server (`pipebolt serve --opcua ...`)."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

PATH = "/pipebolt"


class OpcUaSettings(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    host: str = Field("127.0.0.1", description="address the OPC UA server listens on")
    port: int = Field(4840, ge=1, le=65535, description="its TCP port (4840: the IANA port)")
    anonymous_viewer: bool = Field(
        False,
        description="also accept anonymous sessions, read-only (no method); off: every session "
        "logs in with a token's name and the token",
    )
    trusted_clients: Path | None = Field(
        None,
        description="folder of trusted client certificates (.der/.pem, read at start): only "
        "those clients may open a session; None: any client certificate (the users decide)",
    )
    update_hz: float = Field(10.0, gt=0, le=50, description="variables updated at this rate")
    status_period_s: float = Field(
        1.0, gt=0, description="the controller's status (reason, loop counters) polled every [s]"
    )

    @property
    def endpoint(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"opc.tcp://{host}:{self.port}{PATH}"
