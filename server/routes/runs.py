"""GET /runs, /runs/{id}, /runs/{id}/telemetry.csv, /runs/{id}/run.mcap: recorded runs, read
straight from SQLite (pipebolt.runstore) and the data dir, so they answer even when the
controller is down."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, Query, Response, status
from fastapi.responses import FileResponse

from pipebolt.recording.cache import McapMissingError, run_mcap_file
from pipebolt.recording.recorded import TelemetryError
from server.auth import Viewer
from server.deps import RunStoreDep, SettingsDep, responses
from server.schemas import Detail, Run

router = APIRouter(prefix="/runs", tags=["runs"], dependencies=Viewer)

# a run id is a SQLite INTEGER (64-bit): a larger one is a 422, not an OverflowError (500)
MAX_RUN_ID = 2**63 - 1
RunId = Annotated[int, Path(ge=0, le=MAX_RUN_ID, description="the run's id")]

NOT_FOUND = {
    404: {"description": "no run with this id, or it has no telemetry yet", "model": Detail}
}


def _missing(run_id: int) -> HTTPException:
    return HTTPException(status.HTTP_404_NOT_FOUND, detail=f"run {run_id} not found")


MAX_LIST = 1000


@router.get(
    "",
    summary="Runs, newest first (a page of them)",
    response_model=list[Run],
    responses=responses(401),
)
def list_runs(
    store: RunStoreDep,
    limit: Annotated[int, Query(ge=1, le=MAX_LIST, description="runs per page")] = MAX_LIST,
    before: Annotated[
        int | None, Query(ge=1, le=MAX_RUN_ID, description="runs with id < this (the next page)")
    ] = None,
) -> list[Run]:
    """Each run without its telemetry. A dashboard asks for the page it shows (`limit`): every
    run decoded and validated holds a worker thread, and the GIL, for as long as it takes."""
    return [Run.model_validate(r) for r in store.list_runs(limit, before)]


@router.get(
    "/{run_id}",
    summary="One run",
    response_model=Run,
    responses={**responses(401), **NOT_FOUND},
)
def get_run(run_id: RunId, store: RunStoreDep) -> Run:
    run = store.get_run(run_id)
    if run is None:
        raise _missing(run_id)
    return Run.model_validate(run)


@router.get(
    "/{run_id}/telemetry.csv",
    summary="A run's telemetry as CSV",
    response_class=Response,
    responses={
        200: {"content": {"text/csv": {}}, "description": "one row per sample, SI units"},
        **responses(401),
        **NOT_FOUND,
    },
)
def telemetry_csv(run_id: RunId, store: RunStoreDep) -> Response:
    body = store.telemetry_csv(run_id)
    if body is None:
        if store.get_run(run_id) is None:
            raise _missing(run_id)
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"run {run_id} has no telemetry yet")
    return Response(
        body,
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="run-{run_id}-telemetry.csv"'},
    )


@router.get(
    "/{run_id}/run.mcap",
    summary="A run as MCAP (opens in Foxglove)",
    response_class=Response,
    responses={
        200: {
            "content": {"application/octet-stream": {}},
            "description": "the run's recording, topics and schemas as docs/mcap.md says",
        },
        **responses(401),
        **NOT_FOUND,
        409: {"description": "the telemetry does not fit the configured robot", "model": Detail},
    },
)
def run_mcap(run_id: RunId, store: RunStoreDep, settings: SettingsDep) -> Response:
    """The file the controller wrote when the run ended; for a run without one (older,
    interrupted, or recording off) built from the stored telemetry and summary, then kept."""
    try:
        path = run_mcap_file(store, settings.data_dir, run_id)
    except McapMissingError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=str(exc)) from None
    except TelemetryError as exc:  # recorded with another robot than the server's config
        raise HTTPException(
            status.HTTP_409_CONFLICT, detail=f"run {run_id}: no MCAP can be built: {exc}"
        ) from None
    return FileResponse(path, media_type="application/octet-stream", filename=f"run-{run_id}.mcap")
