"""GET /runs, /runs/{id}, /runs/{id}/telemetry.csv: recorded runs, read straight from SQLite
(pipebolt.runstore), so they answer even when the controller is down."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Response, status

from server.deps import Readable, RunStoreDep, responses
from server.schemas import Detail

router = APIRouter(prefix="/runs", tags=["runs"], dependencies=Readable)

NOT_FOUND = {404: {"description": "no run with this id", "model": Detail}}


def _missing(run_id: int) -> HTTPException:
    return HTTPException(status.HTTP_404_NOT_FOUND, detail=f"run {run_id} not found")


@router.get("", summary="All runs, newest first", responses=responses(401))
def list_runs(store: RunStoreDep) -> list[dict[str, Any]]:
    return list(store.list_runs())


@router.get("/{run_id}", summary="One run", responses={**responses(401), **NOT_FOUND})
def get_run(run_id: int, store: RunStoreDep) -> dict[str, Any]:
    try:
        run = store.get_run(run_id)
    except KeyError:
        run = None
    if run is None:
        raise _missing(run_id)
    return run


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
def telemetry_csv(run_id: int, store: RunStoreDep) -> Response:
    try:
        body = store.telemetry_csv(run_id)
    except KeyError:
        body = None
    if body is None:
        raise _missing(run_id)
    return Response(
        body,
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="run-{run_id}-telemetry.csv"'},
    )
