"""A fit's run selection: the request's runs found in SQL (a sweep, a run filter, or both), counted by
status, and their succeeded ones tabulated (`computation.tabulate`)."""

from __future__ import annotations

from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session

from hjepa_core.configs.planner import LEARNED_KINDS
from hjepa_core.scaling import EQ15_FACTORS
from service import reads
from service.db import Database
from service.fits.computation import MODEL_FACTORS, RunTable, fitted_factors, tabulate
from service.fits.request import FitRequest, FitRequestError, NothingToFit, RunSelection, UnknownSelection
from service.jobs.states import RunStatus
from service.tables import ExperimentSpecRecord, Run, Sweep

MAX_FIT_RUNS = 10_000  # runs one fit may use


def select_runs(session: Session, request: FitRequest) -> RunTable:
    """The request's runs, tabulated (see `service.fits`'s doc). Raises before anything is written."""
    if request.sweep_id is not None and session.get(Sweep, request.sweep_id) is None:
        raise UnknownSelection(f"sweep {request.sweep_id} not found")
    conditions = _conditions(session, request)
    by_status = {status: n for status, n in session.execute(
        sa.select(Run.status, sa.func.count()).where(*conditions).group_by(Run.status))}
    matched = sum(by_status.values())
    if matched == 0:
        raise FitRequestError(("body", "runs") if request.runs else ("body", "sweep_id"), "no runs match the selection")
    succeeded = by_status.get(RunStatus.succeeded, 0)
    if succeeded == 0:
        waiting = ", ".join(f"{n} {s}" for s, n in sorted(by_status.items()))
        raise NothingToFit(f"none of the {matched} selected runs has succeeded yet ({waiting})")
    if succeeded > MAX_FIT_RUNS:
        raise FitRequestError(("body", "runs"), f"{succeeded} runs selected; one fit takes at most {MAX_FIT_RUNS}")
    rows = session.execute(sa.select(Run.id, Run.sweep_id, Run.spec_hash)
                           .where(*conditions, Run.status == RunStatus.succeeded).order_by(Run.id)).all()
    specs = dict(session.execute(sa.select(ExperimentSpecRecord.spec_hash, ExperimentSpecRecord.spec)
                                 .where(ExperimentSpecRecord.spec_hash.in_(sorted({r.spec_hash for r in rows})))).all())
    metrics = reads.latest_metrics(session, [r.id for r in rows])
    selection = {"matched": matched, "by_status": {str(s): n for s, n in sorted(by_status.items())},
                 "succeeded": succeeded}
    factors = request.factors or list(EQ15_FACTORS)
    if MODEL_FACTORS & set(factors):
        learned = [r for r in rows if _planner_kind(specs[r.spec_hash]) in LEARNED_KINDS]
        if len(learned) < len(rows):
            selection["left_out_baselines"] = len(rows) - len(learned)
            rows = learned
            if not rows:
                raise FitRequestError(("body", "factors"), f"factors {sorted(MODEL_FACTORS & set(factors))} "
                                      "need a learned world model; every selected run uses a baseline planner")
    columns = tabulate(request.model_copy(update={"factors": factors}),
                       [(r.id, specs[r.spec_hash], metrics.get(r.id, {})) for r in rows])
    selection["used"] = len(rows)
    factors = fitted_factors(request, columns, selection)
    for name in set(columns) & set(EQ15_FACTORS) - set(factors):
        del columns[name]
    return RunTable(columns, [r.id for r in rows], selection, sorted({r.sweep_id for r in rows}), factors)


def resolved(request: FitRequest, table: RunTable) -> FitRequest:
    """The request with the factors its table was made with (stored with the fit)."""
    return request.model_copy(update={"factors": list(table.factors)})


def _planner_kind(spec: dict[str, Any]) -> str | None:
    planner = spec.get("planner")
    return planner.get("kind") if isinstance(planner, dict) else None


def _conditions(session: Session, request: FitRequest) -> list[sa.ColumnElement[bool]]:
    runs = request.runs or RunSelection()
    filters = reads.RunFilters(sweep_id=request.sweep_id, sweep_ids=runs.sweep_ids, owner=runs.owner, spec=runs.spec,
                              metric=runs.metric)
    try:
        return reads.run_conditions(session, filters)
    except reads.FilterError as error:
        raise FitRequestError(("body", "runs", error.loc[-1]), str(error)) from None


def plan_fit(db: Database, request: FitRequest) -> RunTable:
    """The request's runs, tabulated (raises UnknownSelection, NothingToFit or FitRequestError)."""
    with db.read() as session:
        return select_runs(session, request)
