"""GET /audit: the audit log (server.audit), newest first, paged with `before`."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request

from server.auth import Engineer
from server.deps import responses
from server.schemas import AuditPage

router = APIRouter(tags=["audit"], dependencies=Engineer)


@router.get(
    "/audit",
    summary="The audit log of mutating requests",
    response_model=AuditPage,
    responses=responses(401, 403),
)
def get_audit(
    request: Request,
    limit: Annotated[int, Query(ge=1, le=1000, description="entries per page")] = 100,
    before: Annotated[int | None, Query(ge=1, description="entries with id < this")] = None,
    who: Annotated[str | None, Query(max_length=64, description="only this token name")] = None,
    status: Annotated[int | None, Query(ge=100, le=599, description="only this status")] = None,
) -> AuditPage:
    """Every POST/PUT/DELETE/PATCH the server answered, refused ones included: time (UTC),
    token name and role ('-' when unauthenticated), client address, method and path, SHA-256
    of the body, HTTP status and a short detail. The next page: `before=next_before`."""
    entries = request.app.state.audit.entries(limit, before, who, status)
    next_before = entries[-1]["id"] if len(entries) == limit else None
    return AuditPage(entries=entries, next_before=next_before)
