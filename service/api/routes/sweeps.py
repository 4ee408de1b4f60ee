"""Sweeps: submit (YAML or JSON, idempotent under Idempotency-Key), list, progress, cancel, retry."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Header, Query, Request, Response, status
from fastapi.concurrency import run_in_threadpool

from hjepa_core.configs.documents import parse_document
from hjepa_core.configs.sweep import SweepSpec
from service import control, reads
from service.api.deps import (CurrentUser, DatabaseDep, IdPath, Limit, Offset, SessionDep, SettingsDep,
                              change_owned, get_or_404, wake_services)
from service.api.errors import UnsupportedMediaType
from service.api.limits import CheckedBodyRoute
from service.api.schemas import Outcome, Page, SweepCreated, SweepDetail, SweepOut
from service.tables import IDEMPOTENCY_KEY_LENGTH, Sweep
from service.sweeps import StoredSweep, request_hash, submit_document

router = APIRouter(tags=["sweeps"], route_class=CheckedBodyRoute)

JSON_TYPES = {"application/json"}
YAML_TYPES = {"application/yaml", "application/x-yaml", "text/yaml", "text/x-yaml"}
TEXT_TYPES = {"", "text/plain", "application/octet-stream"}  # the format is detected from the text

DEMO_SWEEP = Path(__file__).resolve().parents[3] / "examples" / "demo_sweep.yaml"


def sweep_body() -> dict[str, Any]:
    """POST /sweeps's request body: a SweepSpec as JSON or YAML, with the demo's main sweep
    (examples/demo_sweep.yaml) as the example of both, where the checkout has it."""
    json_media: dict[str, Any] = {"schema": {"$ref": "#/components/schemas/SweepSpec"}}
    yaml_media: dict[str, Any] = {"schema": {"type": "string", "description": "a SweepSpec written as YAML"}}
    if DEMO_SWEEP.is_file():
        text = DEMO_SWEEP.read_text()
        json_media["example"] = parse_document(text, "yaml")
        yaml_media["example"] = text
    return {"required": True, "content": {"application/json": json_media, "application/yaml": yaml_media}}


def add_sweep_spec_schema(openapi: dict[str, Any]) -> dict[str, Any]:
    """The body of POST /sweeps is read raw (JSON or YAML), so its schema is added by hand."""
    schema = SweepSpec.model_json_schema(ref_template="#/components/schemas/{model}")
    components = openapi.setdefault("components", {}).setdefault("schemas", {})
    components.update(schema.pop("$defs", {}))
    components["SweepSpec"] = schema
    return openapi


def _format(content_type: str | None) -> str | None:
    media = (content_type or "").split(";")[0].strip().lower()
    if media in JSON_TYPES:
        return "json"
    if media in YAML_TYPES:
        return "yaml"
    if media in TEXT_TYPES:
        return None
    raise UnsupportedMediaType(f"unsupported media type {media!r}; send JSON or YAML")


def _created(stored: StoredSweep) -> dict[str, Any]:
    return {"sweep_id": stored.sweep_id, "runs": len(stored.run_ids), "run_ids": stored.run_ids,
            "jobs_created": stored.jobs_created, "jobs_reused": stored.jobs_reused, "replayed": stored.replayed}


@router.post("/sweeps", status_code=status.HTTP_202_ACCEPTED, response_model=SweepCreated,
             openapi_extra={"requestBody": sweep_body()},
             responses={413: {"description": "body too large"}, 415: {"description": "neither JSON nor YAML"},
                        422: {"description": "invalid spec"},
                        429: {"description": "over the member's quota of unfinished runs, or their hourly "
                                              "rate of sweeps or runs (then with Retry-After)"}})
async def create_sweep(
    request: Request,
    response: Response,
    user: CurrentUser,
    db: DatabaseDep,
    settings: SettingsDep,
    idempotency_key: Annotated[str | None, Header(min_length=1, max_length=IDEMPOTENCY_KEY_LENGTH)] = None,
) -> dict[str, Any]:
    """Expand a SweepSpec into runs and stage jobs (one transaction). Repeating the request
    with the same `Idempotency-Key` returns the same sweep instead of creating another."""
    fmt = _format(request.headers.get("content-type"))
    body = await request.body()

    def submit() -> StoredSweep:
        return submit_document(db, user, parse_document(body, fmt), settings, idempotency_key, request_hash(body))

    stored = await run_in_threadpool(submit)
    if not stored.replayed:  # before the scheduler is woken: it would otherwise make it itself
        await run_in_threadpool(request.app.state.sweep_experiments.make_at_submission, stored.sweep_id)
    wake_services(request)
    response.headers["Location"] = f"/sweeps/{stored.sweep_id}"
    return _created(stored)


@router.get("/sweeps", response_model=Page[SweepOut])
def list_sweeps(_: CurrentUser, session: SessionDep, limit: Limit = 50, offset: Offset = 0,
                owner: Annotated[str | None, Query(max_length=64)] = None) -> dict[str, Any]:
    items, total = reads.list_sweeps(session, owner, limit, offset)
    return {"items": items, "total": total, "limit": limit, "offset": offset}


@router.get("/sweeps/{sweep_id}", response_model=SweepDetail)
def get_sweep(sweep_id: IdPath, _: CurrentUser, session: SessionDep) -> dict[str, Any]:
    """The sweep, its spec, and progress: runs per status, jobs per stage and status."""
    return reads.sweep_detail(session, get_or_404(session, Sweep, sweep_id))


@router.post("/sweeps/{sweep_id}/cancel", response_model=Outcome)
def cancel_sweep(sweep_id: IdPath, user: CurrentUser, db: DatabaseDep) -> control.Outcome:
    """Cancel every unfinished run; work that another member's live run needs keeps going."""
    return change_owned(db, user, Sweep, sweep_id, control.cancel_sweep)


@router.post("/sweeps/{sweep_id}/retry-failed", response_model=Outcome)
def retry_failed(sweep_id: IdPath, request: Request, user: CurrentUser, db: DatabaseDep) -> control.Outcome:
    """Re-queue only the failed runs (their failed jobs and what waited on them)."""
    outcome = change_owned(db, user, Sweep, sweep_id, control.retry_sweep)
    wake_services(request)
    return outcome
