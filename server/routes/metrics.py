"""GET /metrics: the Prometheus exposition (server/metrics.py, docs/metrics.md).

Outside /api/v1 and left out of the OpenAPI document on purpose: it is Prometheus' text format
for a scraper, not a JSON resource, and its access rule is its own. It needs a viewer token
(`Authorization: Bearer`, or `?token=`), unless `open_metrics` is set (`serve --open-metrics`,
PIPEBOLT_OPEN_METRICS=true) or reads are open (protect_reads off); a wrong token is a 401 even
then. A scrape never renews the operator-link lease: a scraper is not an operator.
"""

from __future__ import annotations

from fastapi import APIRouter, Depends, Request, Response
from fastapi.requests import HTTPConnection
from prometheus_client.exposition import choose_encoder
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException

from server.auth import SCOPE_FAILURE, SCOPE_IDENTITY, presented_token
from server.commands import ControllerRefused, ControllerUnreachable
from server.metrics import Scrape

PATH = "/metrics"


async def scraper(conn: HTTPConnection) -> None:
    """401 unless the caller has a valid token or the metrics are open (see the module)."""
    settings = conn.app.state.settings
    token = presented_token(conn)
    who = None
    if token is not None:
        credentials = conn.app.state.credentials
        known, who = credentials.lookup_cached(token)
        if not known:
            who = await run_in_threadpool(credentials.verify, token)
    conn.scope[SCOPE_IDENTITY] = who  # no lease renewal (server.auth._identified does one)
    if who is not None:
        return
    conn.scope[SCOPE_FAILURE] = "missing" if token is None else "wrong"
    if token is None and (settings.open_metrics or not settings.protect_reads):
        return
    text = "missing bearer token" if token is None else "missing or wrong bearer token"
    raise HTTPException(401, detail=text, headers={"WWW-Authenticate": "Bearer"})


router = APIRouter()


@router.get(PATH, include_in_schema=False, dependencies=[Depends(scraper)])
async def metrics(request: Request) -> Response:
    state = request.app.state
    try:
        status = await state.commands.status()
    except (ControllerUnreachable, ControllerRefused):
        status = None
    runs = await run_in_threadpool(lambda: state.open_runstore().count_by_result())
    state.metrics.set_scrape(Scrape(status, runs, state.hub.readers))
    encoder, content_type = choose_encoder(request.headers.get("accept", ""))
    body = encoder(state.metrics_registry)  # no await since set_scrape: this scrape's values
    return Response(body, media_type=content_type)
