"""The arguments of `start` (the link's start command), validated, and the run configuration
they make.

All of them describe the simulated cell of the next run (its seed, hole, injected fault and
when that fault starts); a hardware backend's hole is where it is, so there they are refused.
Every refusal is a `Rejected` (HTTP 422) that names the argument and says what is allowed.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, FiniteFloat, ValidationError, field_validator

from backends.sim.config import FAULT_AT, Faults, Uncertainty

from .cell_options import FAULTS
from .refusals import Rejected
from .settings import AppConfig, with_updates


class StartArgs(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    seed: int | None = Field(
        None,
        ge=0,
        description="simulator seed (hole pose, bias, noise), an integer >= 0; "
        "default: the configured seed + the last run's id + 1",
    )
    hole_offset_mm: tuple[FiniteFloat, FiniteFloat] | None = Field(
        None, description="true - nominal hole position in the plate, two numbers x, y [mm]"
    )
    tilt_deg: Annotated[
        float | None,
        Uncertainty.model_fields["tilt_deg"],  # its bounds
        Field(
            description="hole axis tilt [deg], as sim.uncertainty.tilt_deg allows; default: random"
        ),
    ] = None
    fault: Literal[FAULTS] | None = Field(  # type: ignore[valid-type]
        None, description=f"a simulator fault to inject, one of {', '.join(FAULTS)}"
    )

    fault_at: Literal[FAULT_AT] | None = Field(  # type: ignore[valid-type]
        None,
        description="an injected sensor, drive or loop fault starts in this assembly phase "
        f"(one of {', '.join(FAULT_AT)}; default {Faults.model_fields['fault_at'].default})",
    )
    fault_delay_s: Annotated[
        float | None,
        Faults.model_fields["fault_delay_s"],  # its bounds
        Field(description="the injected fault starts this long after fault_at begins [s], >= 0"),
    ] = None

    @field_validator("fault", mode="before")
    @classmethod
    def _empty_is_none(cls, v):
        return v or None


START_ARGS = tuple(StartArgs.model_fields)


def parse_start_args(args: dict) -> StartArgs:
    """Validate start(**args); Rejected names the first bad argument and what is allowed."""
    try:
        return StartArgs.model_validate(args)
    except ValidationError as exc:
        err = exc.errors()[0]
        name = str(err["loc"][0])
        if err["type"] == "extra_forbidden":
            raise Rejected(
                f"unknown start argument {name!r}; allowed: {', '.join(START_ARGS)}", name
            ) from None
        where = ".".join(str(p) for p in err["loc"])
        desc = StartArgs.model_fields[name].description
        raise Rejected(f"{where} = {err['input']!r}: {err['msg']} ({desc})", name) from None


def run_config(
    app: AppConfig, start: StartArgs, *, backend: str, next_seed: int
) -> tuple[AppConfig, int | None]:
    """The next run's configuration and its seed (None on hardware). backend: the kind the
    session drives; next_seed: the seed of a simulated run that names none."""
    if backend != "sim":
        given = [k for k, v in start.model_dump().items() if v is not None]
        if given:
            raise Rejected(
                f"{given[0]} is an argument of the simulator; the {backend} backend drives a "
                "real cell, whose hole is where it is: start it without arguments",
                given[0],
            )
        return app, None
    seed = next_seed if start.seed is None else start.seed
    upd: dict = {"seed": seed}
    if start.hole_offset_mm is not None:
        x, y = start.hole_offset_mm
        upd["uncertainty"] = {"hole_offset_m": [x / 1e3, y / 1e3, 0.0]}
    if start.tilt_deg is not None:
        upd.setdefault("uncertainty", {})["tilt_deg"] = start.tilt_deg
    faults: dict = {start.fault: True} if start.fault else {}
    if start.fault_at is not None:
        faults["fault_at"] = start.fault_at
    if start.fault_delay_s is not None:
        faults["fault_delay_s"] = start.fault_delay_s
    if faults:
        upd["faults"] = faults
    try:
        sim = with_updates(app.sim, upd)
    except ValidationError as exc:  # a bound of SimConfig that StartArgs does not repeat
        raise Rejected(f"invalid start arguments: {exc}", "args") from None
    return app.model_copy(update={"sim": sim}), seed
