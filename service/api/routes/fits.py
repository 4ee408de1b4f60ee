"""Scaling-law fits (Eq. 15): fit stored runs, read a fit back, its plot, a sweep's latest fit.

Any member may fit any runs and read every fit. A small fit runs inside the request, outside any
database transaction (201 with the fit). A large one, past `HJEPA_FIT_SYNC_MAX_WORK`, or any fit
asked for with `Prefer: respond-async`, is queued (202, `Location: /fits/{id}`) and run by a fit
worker; `GET /fits/{id}` shows it queued, running, failed (with its error) or succeeded (the same
body a fit inside its request returns). See `service.fit_submission` and `service.fits`.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Header, Request, Response, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse
from pydantic import BaseModel, Field

from service import fit_submission, fits
from service.api.deps import (
    CurrentUser,
    DatabaseDep,
    IdPath,
    Limit,
    Offset,
    OptionalId,
    SessionDep,
    SettingsDep,
    get_or_404,
    wake_services,
)
from service.api.errors import Conflict, NotFound
from service.api.limits import CheckedBodyRoute
from service.api.routes.artifacts import local_path
from service.api.schemas import Page
from service.jobs.states import FitStatus
from service.tables import Fit, Sweep

router = APIRouter(tags=["fits"], route_class=CheckedBodyRoute)

PNG = "image/png"
RESPOND_ASYNC = "respond-async"  # the preference (RFC 7240) that queues a fit of any size
PREFER_LENGTH = 1_000


class FitAsked(BaseModel):
    """What every fit shows, whatever its status: who asked for what, when."""

    id: int
    name: str
    owner: str
    sweep_id: int | None = Field(description="the sweep asked for (`sweep_id` of the request); null for a run filter")
    sweep_ids: list[int] = Field(description="every sweep whose runs the fit fits: each counts it as its latest fit")
    created_at: datetime
    request: dict[str, Any] = Field(description="the FitRequest as stored (defaults filled in, the factors fitted "
                                                "among them)")
    reused: bool = Field(False, description="true when this is a fit stored before, identical to the one asked for "
                                            "(the same request, its name aside, over the same runs): it is returned, "
                                            "not stored again")


class FitOut(FitAsked):
    run_ids: list[int] = Field(description="the runs fitted, in the order of `table` and the residuals")
    fit: dict[str, Any] = Field(description="params (value, lo, hi, identified), effects, r2, loo_rmse, "
                                            "residuals, warnings, convergence, n_points, ... (as `hjepa fit --json`)")
    selection: dict[str, Any] = Field(description="runs matched, by status, left out, used")
    table: dict[str, list[Any]] = Field(description="the fitted columns: run_id, target, factors, episodes")
    mlflow: dict[str, Any] = Field(description="where the fit was logged, or why it could not be")
    plot_url: str | None
    plot_note: str | None = None
    status: Literal["succeeded"] = "succeeded"


class FitJobOut(FitAsked):
    """A fit without its result: queued, running on a fit worker, or failed (with its error)."""

    run_ids: list[int] = Field(description="the runs it fits (selected when it was asked for)")
    status: Literal["queued", "running", "failed"]
    error: str | None = Field(description="why it failed; while queued again after a lost worker, why")
    attempts: int = Field(description="times a fit worker took it up")
    started_at: datetime | None
    finished_at: datetime | None
    status_url: str = Field(description="poll this (GET) until status is succeeded or failed")


AnyFit = Annotated[FitOut | FitJobOut, Field(discriminator="status")]


def prefers_async(prefer: str | None) -> bool:
    """Whether a `Prefer` header asks for respond-async (RFC 7240: comma-separated, with parameters)."""
    return any(part.split(";")[0].split("=")[0].strip().lower() == RESPOND_ASYNC
               for part in (prefer or "").split(","))


@router.post("/fits", status_code=status.HTTP_201_CREATED, response_model=AnyFit,
             responses={200: {"model": FitOut, "description": "an identical fit was stored before: that one "
                                                               "(`reused`), not stored again"},
                        201: {"description": "fitted inside the request and stored (a FitOut)"},
                        202: {"model": FitJobOut, "description": "a large fit (or Prefer: respond-async): queued; "
                                                                 "poll the Location (GET /fits/{id})"},
                        404: {"description": "unknown sweep"},
                        409: {"description": "no selected run has succeeded yet"},
                        422: {"description": "the runs cannot be fitted as asked (the message says why)"}})
def create_fit(body: fits.FitRequest, user: CurrentUser, db: DatabaseDep, settings: SettingsDep, request: Request,
               response: Response,
               prefer: Annotated[str | None, Header(max_length=PREFER_LENGTH,
                                                    description="respond-async: queue the fit whatever its size")]
               = None) -> dict[str, Any]:
    """Fit Eq. 15 (or any target and factors) over the succeeded runs of a sweep or a run filter,
    store it with its plot, and log it to MLflow: at once, or as a queued job when it is large."""
    try:
        submitted = fit_submission.submit_fit(db, settings, user, body, respond_async=prefers_async(prefer))
    except fits.UnknownSelection as error:
        raise NotFound("sweep", body.sweep_id) from error
    except fits.NothingToFit as error:
        raise Conflict(("body", "sweep_id") if body.sweep_id else ("body", "runs"), str(error)) from None
    except fits.FitRequestError as error:
        raise RequestValidationError([{"loc": error.loc, "msg": str(error), "type": "fit_input"}]) from None
    if submitted.fit.get("reused"):
        response.status_code = status.HTTP_202_ACCEPTED if submitted.queued else status.HTTP_200_OK
        response.headers["Location"] = f"/fits/{submitted.fit['id']}"
    elif submitted.queued:
        wake_services(request)
        response.status_code = status.HTTP_202_ACCEPTED
        response.headers["Location"] = submitted.fit["status_url"]
        if prefers_async(prefer):
            response.headers["Preference-Applied"] = RESPOND_ASYNC
    return submitted.fit


@router.get("/fits", response_model=Page[FitOut])
def list_fits(_: CurrentUser, session: SessionDep, sweep_id: OptionalId = None, limit: Limit = 20,
              offset: Offset = 0) -> dict[str, Any]:
    """Succeeded fits, newest first, optionally of one sweep (a queued fit is read by its id)."""
    items, total = fits.list_fits(session, sweep_id, limit, offset)
    return {"items": items, "total": total, "limit": limit, "offset": offset}


@router.get("/fits/{fit_id}", response_model=AnyFit)
def get_fit(fit_id: IdPath, _: CurrentUser, session: SessionDep) -> dict[str, Any]:
    """The fit: its result once succeeded, else its status (queued, running, failed with its error)."""
    found = fits.get_fit(session, fit_id)
    if found is None:
        raise NotFound("fit", fit_id)
    return found


@router.get("/fits/{fit_id}/plot.png", response_class=FileResponse,
            responses={200: {"content": {PNG: {}}}, 404: {"description": "no such fit, or it has no plot"},
                       409: {"description": "the fit has not succeeded (yet), or the plot is not on this "
                                            "server's artifact root"}})
def fit_plot(fit_id: IdPath, _: CurrentUser, session: SessionDep, settings: SettingsDep) -> FileResponse:
    """Data points and the fitted curve per factor, with the interval band."""
    row = get_or_404(session, Fit, fit_id)
    if row.status != FitStatus.succeeded:
        raise Conflict(("path", "fit_id"), f"fit {fit_id} is {row.status}: it has a plot once it succeeded")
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
    """The sweep's latest succeeded fit."""
    get_or_404(session, Sweep, sweep_id)
    found = fits.latest_sweep_fit(session, sweep_id)
    if found is None:
        raise NotFound("fit of sweep", sweep_id)
    return found
