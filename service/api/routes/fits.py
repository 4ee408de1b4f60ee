"""Scaling-law fits (issue 7): fit stored runs, read a fit back, its plot, a sweep's latest fit.

Any member may fit any runs and read every fit. The fit runs inside the request (seconds for a
few hundred runs and 1,000 resamples) outside any database transaction; see `service.fits`.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from fastapi import APIRouter, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse
from pydantic import BaseModel, Field

from service import fits
from service.api.deps import CurrentUser, DatabaseDep, IdPath, Limit, Offset, OptionalId, SessionDep, SettingsDep
from service.api.errors import Conflict, NotFound
from service.api.limits import CheckedBodyRoute
from service.api.routes.artifacts import local_path
from service.api.schemas import Page
from service.tables import Fit, Sweep

router = APIRouter(tags=["fits"], route_class=CheckedBodyRoute)

PNG = "image/png"


class FitOut(BaseModel):
    id: int
    name: str
    owner: str
    sweep_id: int | None
    created_at: datetime
    request: dict[str, Any] = Field(description="the FitRequest as stored (defaults filled in)")
    run_ids: list[int] = Field(description="the runs fitted, in the order of `table` and the residuals")
    fit: dict[str, Any] = Field(description="params (value, lo, hi, identified), effects, r2, loo_rmse, "
                                            "residuals, warnings, convergence, n_points, ... (as `hjepa fit --json`)")
    selection: dict[str, Any] = Field(description="runs matched, by status, left out, used")
    table: dict[str, list[Any]] = Field(description="the fitted columns: run_id, target, factors, episodes")
    mlflow: dict[str, Any] = Field(description="where the fit was logged, or why it could not be")
    plot_url: str | None
    plot_note: str | None = None


@router.post("/fits", status_code=status.HTTP_201_CREATED, response_model=FitOut,
             responses={404: {"description": "unknown sweep"},
                        409: {"description": "no selected run has succeeded yet"},
                        422: {"description": "the runs cannot be fitted as asked (the message says why)"}})
def create_fit(body: fits.FitRequest, user: CurrentUser, db: DatabaseDep, settings: SettingsDep) -> dict[str, Any]:
    """Fit Eq. 15 (or any target and factors) over the succeeded runs of a sweep or a run filter,
    store it with its plot, and log it to MLflow."""
    try:
        return fits.create_fit(db, settings, user, body)
    except fits.UnknownSelection as error:
        raise NotFound("sweep", body.sweep_id) from error
    except fits.NothingToFit as error:
        raise Conflict(("body", "sweep_id") if body.sweep_id else ("body", "runs"), str(error)) from None
    except fits.FitRequestError as error:
        raise RequestValidationError([{"loc": error.loc, "msg": str(error), "type": "fit_input"}]) from None


@router.get("/fits", response_model=Page[FitOut])
def list_fits(_: CurrentUser, session: SessionDep, sweep_id: OptionalId = None, limit: Limit = 20,
              offset: Offset = 0) -> dict[str, Any]:
    """Fits, newest first, optionally of one sweep."""
    items, total = fits.list_fits(session, sweep_id, limit, offset)
    return {"items": items, "total": total, "limit": limit, "offset": offset}


@router.get("/fits/{fit_id}", response_model=FitOut)
def get_fit(fit_id: IdPath, _: CurrentUser, session: SessionDep) -> dict[str, Any]:
    found = fits.get_fit(session, fit_id)
    if found is None:
        raise NotFound("fit", fit_id)
    return found


@router.get("/fits/{fit_id}/plot.png", response_class=FileResponse,
            responses={200: {"content": {PNG: {}}}, 404: {"description": "no such fit, or it has no plot"},
                       409: {"description": "the plot is not on this server's artifact root"}})
def fit_plot(fit_id: IdPath, _: CurrentUser, session: SessionDep, settings: SettingsDep) -> FileResponse:
    """Data points and the fitted curve per factor, with the interval band."""
    row = session.get(Fit, fit_id)
    if row is None:
        raise NotFound("fit", fit_id)
    if row.plot_uri is None:
        raise NotFound("plot of fit", fit_id)
    path = local_path(row.plot_uri, settings.artifact_dir)
    if path is None:
        raise Conflict(("path", "fit_id"), f"the plot of fit {fit_id} lives at {row.plot_uri}, outside this "
                                           "server's artifact root; fetch it from there")
    if not path.is_file():
        raise NotFound("plot file of fit", fit_id)
    return FileResponse(path, media_type=PNG)


@router.get("/sweeps/{sweep_id}/fit", response_model=FitOut, responses={404: {"description": "no sweep, or no fit"}})
def sweep_fit(sweep_id: IdPath, _: CurrentUser, session: SessionDep) -> dict[str, Any]:
    """The sweep's latest fit."""
    if session.get(Sweep, sweep_id) is None:
        raise NotFound("sweep", sweep_id)
    found = fits.latest_sweep_fit(session, sweep_id)
    if found is None:
        raise NotFound("fit of sweep", sweep_id)
    return found
