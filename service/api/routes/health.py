"""Liveness and readiness (no token needed)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from service.api.deps import DatabaseDep
from service.api.limits import CheckedBodyRoute
from service.db import DatabaseError, current_revision, head_revision

router = APIRouter(tags=["health"], route_class=CheckedBodyRoute)


@router.get("/health")
def health() -> dict[str, str]:
    """The process answers."""
    return {"status": "ok"}


@router.get("/ready", responses={503: {"description": "database unreachable or not migrated"}})
def ready(db: DatabaseDep) -> JSONResponse:
    """The database answers and its schema is at the migrations' head."""
    try:
        revision = current_revision(db.engine)
    except DatabaseError as error:
        return JSONResponse(status_code=503, content={"status": "unavailable", "database": type(error).__name__})
    head = head_revision(db.url)
    if revision != head:
        return JSONResponse(status_code=503, content={"status": "migrations pending", "revision": revision,
                                                      "head": head})
    return JSONResponse(content={"status": "ready", "revision": revision})
