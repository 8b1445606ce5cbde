"""ASGI middleware: one audit entry per mutating request (POST, PUT, DELETE, PATCH), whatever
its answer (2xx, 401, 403, 404, 409, 422, 5xx).

It passes the body through to the route unchanged while hashing it, watches the status the
route answers, and records the entry after the response has gone out, on the AuditLog's queue:
nothing is added before the route runs, so stop is not slower. The identity comes from
server.auth, which leaves it in the request's scope. A body the route did not read (a 401
before the body) is read to its end after the response, so the digest is always of the whole
body as received.
"""

from __future__ import annotations

import hashlib
import json
import logging
from typing import Any

from server.auth import SCOPE_FAILURE, SCOPE_IDENTITY

log = logging.getLogger("pipebolt.audit")
MUTATING = frozenset({"POST", "PUT", "DELETE", "PATCH"})
MAX_DETAIL_BODY = 4096  # bytes of an error answer kept to find its `detail`
# an accepted lease heartbeat changes nothing and comes 2-4 times a second from every open
# dashboard: recorded, it pushed every other entry out of the dashboard's audit panel within
# a minute. A refused one (401) is recorded; the lease's link events are audited (server.lease).
UNAUDITED_OK = ("/heartbeat", 204)


class AuditMiddleware:
    def __init__(self, app: Any) -> None:
        self.app = app

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope["method"] not in MUTATING:
            await self.app(scope, receive, send)
            return
        digest = hashlib.sha256()
        seen = {"status": 500, "more_body": True, "answer": bytearray()}

        async def hashing_receive() -> dict:
            message = await receive()
            if message["type"] == "http.request":
                digest.update(message.get("body", b""))
                seen["more_body"] = message.get("more_body", False)
            elif message["type"] == "http.disconnect":
                seen["more_body"] = False
            return message

        async def watching_send(message: dict) -> None:
            if message["type"] == "http.response.start":
                seen["status"] = message["status"]
            elif message["type"] == "http.response.body" and seen["status"] >= 400:
                answer = seen["answer"]
                if len(answer) < MAX_DETAIL_BODY:
                    answer += message.get("body", b"")[: MAX_DETAIL_BODY - len(answer)]
            await send(message)

        try:
            await self.app(scope, hashing_receive, watching_send)
        finally:
            while seen["more_body"]:  # the part of the body the route did not read
                await hashing_receive()
            self._record(scope, digest.hexdigest(), seen["status"], bytes(seen["answer"]))

    @staticmethod
    def _record(scope: dict, body_sha256: str, status: int, answer: bytes) -> None:
        audit = getattr(scope["app"].state, "audit", None) if "app" in scope else None
        if audit is None:
            return
        if scope["path"].endswith(UNAUDITED_OK[0]) and status == UNAUDITED_OK[1]:
            return
        who = scope.get(SCOPE_IDENTITY)
        client = scope.get("client")
        detail = _detail(answer) if status >= 400 else ""
        if who is None and scope.get(SCOPE_FAILURE) == "wrong" and not detail:
            detail = "wrong token"
        try:
            audit.record(
                who=who.name if who else "-",
                role=who.role.label if who else "-",
                client=client[0] if client else "-",
                route=f"{scope['method']} {scope.get('root_path', '')}{scope['path']}",
                body_sha256=body_sha256,
                status=status,
                detail=detail,
            )
        except Exception:  # never let the audit log break a request
            log.exception("audit record failed")


def _detail(answer: bytes) -> str:
    """The `detail` of an error answer in a few words (422: the first field and message)."""
    try:
        body = json.loads(answer)
    except (ValueError, UnicodeDecodeError):
        return answer[:120].decode(errors="replace")
    d = body.get("detail") if isinstance(body, dict) else body
    if isinstance(d, list) and d and isinstance(d[0], dict):
        loc = ".".join(str(p) for p in d[0].get("loc", []) if p != "body")
        return f"{loc}: {d[0].get('msg', '')}" if loc else str(d[0].get("msg", ""))
    return str(d)[:300]
