"""Request and response bodies of the REST API, with units in the descriptions.

Vectors of 6 are in the control (tool) frame, axes x, y, z, rx, ry, rz (docs/conventions.md).
The gain bodies are built from controller.config.GainsConfig: its fields, types and bounds.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model

from controller.axes import AXES
from controller.config import GainsConfig

State = Literal["idle", "calibrating", "running", "paused", "stopping", "stopped", "fault"]


def _gain_fields(optional: bool) -> dict[str, Any]:
    """GainsConfig's fields with their types (and so their bounds) and descriptions; optional:
    each may be left out (None)."""
    fields: dict[str, Any] = {}
    for name, f in GainsConfig.model_fields.items():
        kind = f.rebuild_annotation()  # Annotated[..., Bound(...)]: validates and documents it
        if optional:
            fields[name] = (kind | None, Field(None, description=f.description))
        else:
            fields[name] = (kind, Field(description=f.description))
    return fields


class _GainsUpdateBase(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"damping": [400, 400, 300, 0.5, 0.5, 0.1]}]},
    )

    def changes(self) -> dict[str, Any]:
        """The fields the client set (explicit nulls are dropped)."""
        return self.model_dump(exclude_none=True)


Gains = create_model(
    "Gains",
    __doc__="Admittance gains and the wrench the tool applies while screwing in.",
    **_gain_fields(optional=False),
)
GainsUpdate = create_model(
    "GainsUpdate",
    __base__=_GainsUpdateBase,
    __doc__="Any subset of the gains. Applied all together or not at all.",
    **_gain_fields(optional=True),
)


class LoopStats(BaseModel):
    """Timing of the control loop as the controller reports it (extra keys pass through)."""

    model_config = ConfigDict(extra="allow")
    period_s: float | None = Field(None, description="control period [s]")
    cycles: int | None = Field(None, description="cycles run since the controller started")
    overruns: int | None = Field(None, description="cycles that missed their deadline")


class Fault(BaseModel):
    model_config = ConfigDict(extra="allow")
    reason: str = Field(description="why the controller faulted, in words")


class AuditHealth(BaseModel):
    ok: bool = Field(description="the last write to the audit table succeeded")
    error: str | None = Field(None, description="why the audit table cannot be written")
    pending: int = Field(0, description="entries waiting to be written")
    dropped: int = Field(0, description="entries dropped while waiting (queue full)")


class ViewHealth(BaseModel):
    """The 3D view's process (server/view_process.py)."""

    ready: bool = Field(description="its viser listens: /view/ answers")
    pid: int | None = Field(None, description="its process id")
    port: int = Field(description="viser's loopback port")
    starts: int = Field(0, description="how often it was started (1: never restarted)")
    last_exit: int | None = Field(None, description="the exit status it last ended with")
    last_error: str | None = Field(None, description="why it last ended or failed to start")


class LeaseView(BaseModel):
    """The operator-link lease (docs/link-protocol.md): renewed by every authenticated request,
    POST /heartbeat and each frame a telemetry websocket client sends."""

    model_config = ConfigDict(extra="allow")
    enabled: bool = Field(description="false: no operator link is watched (headless)")
    armed: bool | None = Field(None, description="a run moves the arm: the lease is watched")
    age_s: float | None = Field(None, description="since the last renewal [s]")
    timeout_s: float | None = Field(None, description="link_timeout_s [s]")
    on_link_loss: str | None = Field(None, description="hold, retract or continue")
    last_loss: dict[str, Any] | None = Field(None, description="the last link_lost event")


class Status(BaseModel):
    """The controller's state. Unknown keys the controller adds are passed through."""

    model_config = ConfigDict(extra="allow")
    state: State
    phase: str | None = Field(None, description="assembly phase while running")
    result: str | None = Field(None, description="result code of the last run")
    backend: str | None = Field(None, description="backend the controller drives (sim, ...)")
    loop: LoopStats | None = None
    fault: Fault | None = Field(None, description="last fault, if any")
    audit: AuditHealth | None = Field(None, description="the server's audit log (server side)")
    credentials_problem: str | None = Field(
        None, description="tokens.json turned invalid while running (the last good one is used)"
    )
    lease: LeaseView | None = Field(None, description="the operator-link watchdog")
    view: ViewHealth | None = Field(None, description="the 3D view's process (server side)")


class Accepted(BaseModel):
    """A command the controller accepted; `data` is what it replied."""

    accepted: bool = True
    command: str
    data: dict[str, Any] = Field(default_factory=dict)


class Run(BaseModel):
    """One recorded run (pipebolt.runstore); its telemetry is a separate CSV download."""

    model_config = ConfigDict(extra="allow")
    id: int
    started_at: str = Field(description="wall time, ISO 8601 UTC")
    finished_at: str | None = Field(None, description="wall time; null while running")
    state: Literal["running", "finished", "stopped", "fault", "interrupted"]
    success: bool | None = None
    result: str | None = Field(None, description="result code: ok, hole_not_found, ...")
    summary: dict[str, Any] = Field(default_factory=dict)
    has_telemetry: bool = False


class GainBound(BaseModel):
    """What one gain field must be (controller.config.Bound)."""

    size: int = Field(description="6: one value per axis; 1: a single value")
    units: list[str] = Field(description="of x, y, z and of rx, ry, rz; or the one unit")
    gt: float | None = Field(description="every value must be > this (null: no such bound)")
    ge: float | None = Field(description="every value must be >= this (null: no such bound)")
    allowed: str = Field(description="the range in words, e.g. 'finite and > 0'")
    description: str = Field(description="what the field is")


class ApiConfig(BaseModel):
    viser_port: int = Field(description="port of the viser 3D view on the same host")
    telemetry_rate_hz: float = Field(description="default rate of WS /api/v1/telemetry [Hz]")
    api_version: str
    axes: list[str] = Field(description="axis names of every 6-vector, in order")
    gain_bounds: dict[str, GainBound] = Field(
        description="per gain field of GET/PUT /gains, in order: its bounds and units"
    )


def axes() -> list[str]:
    return list(AXES)


def gain_bounds() -> dict[str, GainBound]:
    """The bounds of GainsConfig's fields, as GET /config reports them."""
    return {
        name: GainBound(**b.as_dict(), description=GainsConfig.model_fields[name].description or "")
        for name, b in GainsConfig.bounds().items()
    }


class Detail(BaseModel):
    """Error body: what went wrong, in words."""

    detail: str


class ForbiddenBody(BaseModel):
    """403: the token is valid but its role is too small."""

    detail: str = Field(description="e.g. \"needs the operator role; token 'ann' has viewer\"")
    needed_role: str = Field(description="the smallest role this route accepts")
    role: str = Field(description="the caller's role")


class WhoAmI(BaseModel):
    """The caller's token."""

    name: str = Field(description="the token's name ('engineer' for PIPEBOLT_TOKEN)")
    role: Literal["viewer", "operator", "engineer"]
    allowed: list[str] = Field(description="'METHOD /path' of every route this role may call")
    reads_open: bool = Field(description="GET routes answer without a token (protect_reads off)")


class AuditEntry(BaseModel):
    id: int
    at: str = Field(description="wall time, ISO 8601 UTC")
    who: str = Field(description="token name; '-' unauthenticated; 'controller' for its events")
    role: str = Field(description="viewer, operator, engineer or '-'")
    client: str = Field(description="client address")
    route: str = Field(description="method and path, e.g. 'POST /api/v1/start'")
    body_sha256: str = Field(description="SHA-256 of the request body (hex)")
    status: int = Field(description="HTTP status of the answer")
    detail: str = Field(description="why it was refused, in a few words ('' when accepted)")


class AuditPage(BaseModel):
    entries: list[AuditEntry]
    next_before: int | None = Field(description="pass as `before` for the next page (null: end)")
