"""Fits as rows of `fits`: an identical fit found, a fit stored with its sweeps, and stored fits read
back as the API shows them (`fit_dict`, `fit_job_dict`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session

from hjepa_core.configs.base import content_hash
from service.db import Database
from service.fits.computation import RunTable, json_safe
from service.fits.publishing import PLOT_FILE, ComputedFit, compute_fit
from service.fits.request import FitRequest, UnknownSelection
from service.fits.selection import plan_fit, resolved
from service.jobs.states import FitStatus
from service.settings import Settings
from service.sweep_experiments import sweep_experiments
from service.tables import HASH_LENGTH, Fit, Sweep, User, fit_sweeps



def create_fit(db: Database, settings: Settings, user: User, request: FitRequest) -> dict[str, Any]:
    """Select, fit, plot, write the artifact, log to MLflow, store the row; the stored fit (fit_dict).
    An identical fit stored already is returned instead (`reused`)."""
    table = plan_fit(db, request)
    request = resolved(request, table)
    return stored_identical(db, request, table) or fit_and_store(db, settings, user, request, table)


def fit_identity(request: FitRequest, table: RunTable) -> str:
    """What makes two fits the same fit: the request (its name aside, a label) and the table of runs."""
    asked = request.model_dump(mode="json", exclude={"name"})
    return content_hash({"request": asked, "table": json_safe(table.columns)}, length=HASH_LENGTH)


def stored_identical(db: Database, request: FitRequest, table: RunTable) -> dict[str, Any] | None:
    """The newest stored fit identical to this one (succeeded, or queued or running), marked `reused`;
    None if there is none. A failed one does not count: asking again fits again."""
    identity = fit_identity(request, table)
    with db.read() as session:
        found = session.execute(sa.select(Fit, User.name).join(User, User.id == Fit.owner_id)
                                .where(Fit.identity == identity, Fit.status != FitStatus.failed)
                                .order_by(Fit.id.desc()).limit(1)).first()
        if found is None:
            return None
        row, owner = found
        return {**fit_dict(row, owner, fit_sweep_ids(session, [row.id]).get(row.id, [])), "reused": True}


def record_fit_sweeps(session: Session, fit_id: int, request: FitRequest, table: RunTable) -> list[int]:
    """The fit's sweeps (`fit_sweeps`): the requested sweep and every sweep whose runs it fits."""
    sweep_ids = sorted({*table.sweep_ids, *([request.sweep_id] if request.sweep_id is not None else [])})
    existing = set(session.scalars(sa.select(Sweep.id).where(Sweep.id.in_(sweep_ids))))  # none deleted meanwhile
    kept = [sweep_id for sweep_id in sweep_ids if sweep_id in existing]
    if kept:
        session.execute(sa.insert(fit_sweeps), [{"fit_id": fit_id, "sweep_id": sweep_id} for sweep_id in kept])
    return kept


def fit_sweep_ids(session: Session, fit_ids: Sequence[int]) -> dict[int, list[int]]:
    out: dict[int, list[int]] = {fit_id: [] for fit_id in fit_ids}
    if fit_ids:
        for fit_id, sweep_id in session.execute(sa.select(fit_sweeps.c.fit_id, fit_sweeps.c.sweep_id)
                                                .where(fit_sweeps.c.fit_id.in_(list(fit_ids)))
                                                .order_by(fit_sweeps.c.sweep_id)):
            out[fit_id].append(sweep_id)
    return out


def of_sweep(sweep_id: int) -> sa.ColumnElement[bool]:
    """Fits whose runs include the sweep's: fitted to it alone or across it and others."""
    return Fit.id.in_(sa.select(fit_sweeps.c.fit_id).where(fit_sweeps.c.sweep_id == sweep_id))


def fit_and_store(db: Database, settings: Settings, user: User, request: FitRequest, table: RunTable) -> dict[str, Any]:
    """Fit a planned table now and store it succeeded. The slow part runs outside any transaction;
    the row (and its sweeps) is written last, in one transaction."""
    computed = compute_fit(settings, user.name, request, table, sweep_experiments(db, settings))
    with db.write() as session:
        if request.sweep_id is not None and session.get(Sweep, request.sweep_id) is None:
            raise UnknownSelection(f"sweep {request.sweep_id} not found")  # deleted while we fitted
        row = Fit(owner_id=user.id, sweep_id=request.sweep_id, name=request.name, spec=request.model_dump(mode="json"),
                  status=FitStatus.succeeded, run_ids=table.run_ids, identity=fit_identity(request, table),
                  **result_columns(computed))
        session.add(row)
        session.flush()
        return fit_dict(row, user.name, record_fit_sweeps(session, row.id, request, table))


def result_columns(computed: ComputedFit) -> dict[str, Any]:
    """A succeeded fit's columns of `fits`: point estimates in `parameters`, their intervals (and the
    effects) in `intervals`, everything else the fitter reported plus the table in `diagnostics`."""
    result = computed.result
    params = result["params"]
    rest = {k: v for k, v in result.items() if k not in ("params", "effects")}
    intervals = {name: {k: v for k, v in est.items() if k != "value"} for name, est in params.items()}
    return {"parameters": {name: est["value"] for name, est in params.items()},
            "intervals": {"confidence": result["confidence"], "n_bootstrap": result["n_bootstrap"],
                          "params": intervals, "effects": result["effects"]},
            "diagnostics": {"fit": rest, **computed.diagnostics}, "plot_uri": computed.plot_uri}


def fit_dict(row: Fit, owner: str, sweep_ids: Sequence[int] = ()) -> dict[str, Any]:
    """A stored fit as the API returns it; `fit` has the fitter's own shape (`ScalingFit.to_dict()`).
    `sweep_ids`: the sweeps whose runs it fits (`fit_sweep_ids`). A fit without its result yet
    (queued, running) or without one at all (failed): `fit_job_dict`."""
    if row.status != FitStatus.succeeded:
        return fit_job_dict(row, owner, sweep_ids)
    diagnostics = row.diagnostics
    intervals = row.intervals
    params = {name: {"value": value, **intervals["params"][name]} for name, value in row.parameters.items()}
    return {"id": row.id, "name": row.name, "owner": owner, "sweep_id": row.sweep_id, "sweep_ids": list(sweep_ids),
            "created_at": row.created_at, "request": row.spec, "run_ids": row.run_ids,
            "fit": {**diagnostics["fit"], "params": params, "effects": intervals["effects"]},
            "selection": diagnostics["selection"], "table": diagnostics["table"], "mlflow": diagnostics["mlflow"],
            "plot_url": f"/fits/{row.id}/{PLOT_FILE}" if row.plot_uri else None,
            "plot_note": diagnostics.get("plot", {}).get("note"), "status": row.status}


def fit_job_dict(row: Fit, owner: str, sweep_ids: Sequence[int] = ()) -> dict[str, Any]:
    """A queued, running or failed fit: what was asked, its status, and a failure's error."""
    return {"id": row.id, "name": row.name, "owner": owner, "sweep_id": row.sweep_id, "sweep_ids": list(sweep_ids),
            "created_at": row.created_at, "request": row.spec, "run_ids": row.run_ids, "status": row.status, "error": row.error,
            "attempts": row.attempts, "started_at": row.started_at, "finished_at": row.finished_at,
            "status_url": f"/fits/{row.id}"}


def get_fit(session: Session, fit_id: int) -> dict[str, Any] | None:
    found = session.execute(sa.select(Fit, User.name).join(User, User.id == Fit.owner_id)
                            .where(Fit.id == fit_id)).first()
    return None if found is None else fit_dict(*found, fit_sweep_ids(session, [fit_id])[fit_id])


def latest_sweep_fit(session: Session, sweep_id: int) -> dict[str, Any] | None:
    """The sweep's latest succeeded fit: of its runs alone or of them and other sweeps' (`of_sweep`)."""
    found = session.execute(sa.select(Fit, User.name).join(User, User.id == Fit.owner_id)
                            .where(of_sweep(sweep_id), Fit.status == FitStatus.succeeded)
                            .order_by(Fit.id.desc()).limit(1)).first()
    return None if found is None else fit_dict(*found, fit_sweep_ids(session, [found[0].id])[found[0].id])


def list_fits(session: Session, sweep_id: int | None, limit: int, offset: int) -> tuple[list[dict[str, Any]], int]:
    """Succeeded fits, newest first, optionally those whose runs include a sweep's (a queued one is read
    by its id)."""
    conditions = [Fit.status == FitStatus.succeeded] + ([of_sweep(sweep_id)] if sweep_id is not None else [])
    total = session.scalar(sa.select(sa.func.count()).select_from(Fit).where(*conditions)) or 0
    rows = session.execute(sa.select(Fit, User.name).join(User, User.id == Fit.owner_id).where(*conditions)
                           .order_by(Fit.id.desc()).limit(limit).offset(offset)).all()
    sweeps = fit_sweep_ids(session, [row.id for row, _ in rows])
    return [fit_dict(row, owner, sweeps[row.id]) for row, owner in rows], total
