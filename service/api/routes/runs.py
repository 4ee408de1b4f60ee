"""Runs: filtered, paginated listing; one run with its jobs and metrics; cancel; retry."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request

from service import control, reads
from service.api.deps import (CurrentUser, DatabaseDep, IdPath, Limit, Offset, OptionalId, SessionDep, change_owned,
                              get_or_404, wake_services)
from service.api.limits import CheckedBodyRoute
from service.api.schemas import MetricOut, Outcome, Page, RunDetail, RunOut
from service.tables import Metric, Run
from service.jobs.states import RunStatus

router = APIRouter(tags=["runs"], route_class=CheckedBodyRoute)

MAX_FILTERS = 20


@router.get("/runs", response_model=Page[RunOut])
def list_runs(
    _: CurrentUser,
    session: SessionDep,
    sweep_id: OptionalId = None,
    status: RunStatus | None = None,
    owner: Annotated[str | None, Query(max_length=64)] = None,
    spec: Annotated[list[str], Query(max_length=MAX_FILTERS,
                                     description="PATH=VALUE on the run's spec, e.g. model.preset=nano")] = [],  # noqa: B006
    metric: Annotated[list[str], Query(max_length=MAX_FILTERS, description=reads.METRIC_FILTER_HELP,
                                       json_schema_extra={"items": {"type": "string",
                                                                    "pattern": reads.METRIC_FILTER_PATTERN}})] = [],  # noqa: B006
    field: Annotated[list[str], Query(max_length=MAX_FILTERS,
                                      description="a spec field path whose value each run shows under `fields`, "
                                                  "e.g. model.levels (repeatable)")] = [],  # noqa: B006
    limit: Limit = 50,
    offset: Offset = 0,
) -> dict[str, Any]:
    """Runs in id order. Filters combine with AND; `spec` and `metric` may repeat. `field` adds the
    value of any spec field to each run (grid fields are in `params` already)."""
    filters = reads.RunFilters(sweep_id=sweep_id, status=status, owner=owner, spec=spec, metric=metric)
    items, total = reads.list_runs(session, filters, limit, offset, fields=field)
    return {"items": items, "total": total, "limit": limit, "offset": offset}


@router.get("/runs/{run_id}", response_model=RunDetail)
def get_run(run_id: IdPath, _: CurrentUser, session: SessionDep) -> dict[str, Any]:
    return reads.run_detail(session, get_or_404(session, Run, run_id))


@router.get("/runs/{run_id}/metrics", response_model=list[MetricOut])
def run_metrics(run_id: IdPath, _: CurrentUser, session: SessionDep,
                key: Annotated[str | None, Query(max_length=128)] = None) -> list[Metric]:
    """Every stored value (all steps) of the run's metrics, optionally of one key."""
    return reads.metric_values(session, get_or_404(session, Run, run_id).id, key)


@router.post("/runs/{run_id}/cancel", response_model=Outcome)
def cancel_run(run_id: IdPath, user: CurrentUser, db: DatabaseDep) -> control.Outcome:
    return change_owned(db, user, Run, run_id, control.cancel_run)


@router.post("/runs/{run_id}/retry", response_model=Outcome)
def retry_run(run_id: IdPath, request: Request, user: CurrentUser, db: DatabaseDep) -> control.Outcome:
    outcome = change_owned(db, user, Run, run_id, lambda session, run: control.retry_failed(session, [run.id]))
    wake_services(request)
    return outcome
