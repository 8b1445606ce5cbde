"""Request and response bodies of the REST API, with units and bounds in the descriptions.

Vectors of 6 are in the control (tool) frame, axes x, y, z, rx, ry, rz (docs/conventions.md).
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

AXES = ("x", "y", "z", "rx", "ry", "rz")
State = Literal["idle", "calibrating", "running", "stopping", "stopped", "fault"]


def _vector6(name: str, lower: float | None, strict: bool, units: tuple[str, str]):
    """A validator for a 6-vector whose message names the element, its axis and the range."""
    need = "finite" if lower is None else f"finite and {'>' if strict else '>='} {lower:g}"

    def check(values: list[float]) -> list[float]:
        for i, v in enumerate(values):
            bad = not math.isfinite(v) or (
                lower is not None and (v <= lower if strict else v < lower)
            )
            if bad:
                unit = units[i >= 3]
                raise ValueError(f"{name}[{i}] ({AXES[i]}) = {v} {unit}: must be {need}")
        return values

    return Annotated[
        list[float],
        Field(min_length=6, max_length=6),
        AfterValidator(check),
    ]


Mass6 = _vector6("mass", 0.0, True, ("kg", "kg*m^2"))
Damping6 = _vector6("damping", 0.0, True, ("N*s/m", "N*m*s/rad"))
Stiffness6 = _vector6("stiffness", 0.0, False, ("N/m", "N*m/rad"))
Wrench6 = _vector6("desired_wrench", None, False, ("N", "N*m"))


def _cutoff(v: float) -> float:
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"filter_cutoff_hz = {v} Hz: must be finite and > 0")
    return v


class Gains(BaseModel):
    """Admittance gains and the wrench the tool applies while screwing in."""

    mass: Mass6 = Field(
        description="virtual mass [kg] (x, y, z) and inertia [kg*m^2] (rx, ry, rz); each > 0"
    )
    damping: Damping6 = Field(description="virtual damping [N*s/m] x3, [N*m*s/rad] x3; each > 0")
    stiffness: Stiffness6 = Field(
        description="virtual stiffness [N/m] x3, [N*m/rad] x3; each >= 0 (0 = force control)"
    )
    desired_wrench: Wrench6 = Field(
        description="wrench the tool applies [N] x3, [N*m] x3 (fz > 0 pushes into the hole)"
    )
    filter_cutoff_hz: Annotated[float, AfterValidator(_cutoff)] = Field(
        description="wrench low-pass cut-off [Hz], > 0 (the controller also needs < 1/(2 dt))"
    )


class GainsUpdate(BaseModel):
    """Any subset of the gains. Applied all together or not at all."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"damping": [400, 400, 300, 0.5, 0.5, 0.1]}]},
    )

    mass: Mass6 | None = Field(None, description=Gains.model_fields["mass"].description)
    damping: Damping6 | None = Field(None, description=Gains.model_fields["damping"].description)
    stiffness: Stiffness6 | None = Field(
        None, description=Gains.model_fields["stiffness"].description
    )
    desired_wrench: Wrench6 | None = Field(
        None, description=Gains.model_fields["desired_wrench"].description
    )
    filter_cutoff_hz: Annotated[float, AfterValidator(_cutoff)] | None = Field(
        None, description=Gains.model_fields["filter_cutoff_hz"].description
    )

    def changes(self) -> dict[str, Any]:
        """The fields the client set (explicit nulls are dropped)."""
        return self.model_dump(exclude_none=True)


class LoopStats(BaseModel):
    """Timing of the control loop as the controller reports it (extra keys pass through)."""

    model_config = ConfigDict(extra="allow")
    period_s: float | None = Field(None, description="control period [s]")
    cycles: int | None = Field(None, description="cycles run since the controller started")
    overruns: int | None = Field(None, description="cycles that missed their deadline")


class Fault(BaseModel):
    model_config = ConfigDict(extra="allow")
    reason: str = Field(description="why the controller faulted, in words")


class Status(BaseModel):
    """The controller's state. Unknown keys the controller adds are passed through."""

    model_config = ConfigDict(extra="allow")
    state: State
    phase: str | None = Field(None, description="assembly phase while running")
    result: str | None = Field(None, description="result code of the last run")
    backend: str | None = Field(None, description="backend the controller drives (sim, ...)")
    loop: LoopStats | None = None
    fault: Fault | None = Field(None, description="last fault, if any")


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


class ApiConfig(BaseModel):
    viser_port: int = Field(description="port of the viser 3D view on the same host")
    telemetry_rate_hz: float = Field(description="default rate of WS /api/v1/telemetry [Hz]")
    api_version: str


class Detail(BaseModel):
    """Error body: what went wrong, in words."""

    detail: str
