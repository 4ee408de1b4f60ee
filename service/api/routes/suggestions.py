"""The next most informative cells of a sweep: `GET /sweeps/{id}/suggest?n=3`.

Any member may ask about any sweep. The answer is computed from the sweep's latest succeeded fit
(409 without one) and writes nothing; see `service.suggestions` and, for the method,
`hjepa_core.scaling.suggest`.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query
from pydantic import BaseModel, Field

from hjepa_core.scaling.suggest import RANKS
from service import fits, suggestions
from service.api.deps import CurrentUser, DatabaseDep, IdPath
from service.api.errors import Conflict, NotFound

router = APIRouter(tags=["fits"])


class Suggested(BaseModel):
    rank: int = Field(description="1 = the most informative cell")
    cell: dict[str, float] = Field(description="the cell's factors as the fit counts them: P, D, L")
    settings: dict[str, Any] = Field(description="the spec fields that make the cell: model.preset, data.fraction, "
                                                 "model.levels")
    runs: int = Field(description="runs the sweep document makes (seeds x the sweep's other grid axes)")
    widths_now: dict[str, float | None] = Field(description="alpha_F -> the fit's interval width (None: unidentified)")
    widths_after: dict[str, float | None] = Field(description="the expected width after this cell's runs")
    widths_after_batch: dict[str, float | None] = Field(description="after this cell's runs and those ranked above")
    identifies: list[str] = Field(description="exponents this cell identifies (a third value of their factor)")
    gain: float = Field(description="sum of 1 - width_after / width_now over the exponents, + 1 per one identified")
    cpu_seconds: float | None = Field(description="the cell's expected cost (all its runs); None when no run's "
                                                  "cost was measured")
    predicted: dict[str, float | None] = Field(description="the law's y at the cell (see `y`): value, lo, hi")
    noise_sd: float | None = Field(description="one run's noise at the cell, on y's scale (None for a cell at a new "
                                               "value of a factor the fit held constant: the fit cannot predict it)")
    notes: list[str]
    sweep: dict[str, Any] = Field(description="a SweepSpec for just this cell: POST it to /sweeps (`hjepa submit`)")


class SuggestionsOut(BaseModel):
    sweep_id: int
    fit_id: int = Field(description="the fit whose bootstrap draws were used (the sweep's latest)")
    rank: Literal[RANKS]
    factors: list[str]
    y: str = Field(description="what the law predicts (each suggestion's `predicted`): 1 - success_rate for Eq. 15")
    draws: int = Field(description="bootstrap draws used")
    candidates: int = Field(description="cells considered")
    widths_now: dict[str, float | None]
    held: dict[str, list[float]] = Field(description="factors of Eq. 15 the fit left out, with the values the fitted "
                                                     "runs have: cells at new values of them are candidates too")
    cost_model: dict[str, Any] | None = Field(description="cpu_seconds = scale * P^exponent per run, fitted to the "
                                                          "fitted runs' measured stage times")
    cost_note: str | None
    method: str
    suggestions: list[Suggested]


@router.get("/sweeps/{sweep_id}/suggest", response_model=SuggestionsOut,
            responses={404: {"description": "no such sweep"},
                       409: {"description": "the sweep has no succeeded fit, or its fit cannot give suggestions "
                                            "(no bootstrap draws, factors other than P, D, L)"}})
def suggest(sweep_id: IdPath, _: CurrentUser, db: DatabaseDep,
            n: Annotated[int, Query(ge=1, le=suggestions.MAX_SUGGESTIONS, description="how many cells")] = 3,
            rank: Annotated[Literal[RANKS], Query(description="gain, or gain per CPU-second")] = "gain",
            ) -> dict[str, Any]:
    """The n (P, D, L) cells whose runs would shrink the exponents' bootstrap intervals most, each with
    the expected interval widths after its runs, their cost in CPU-seconds and a ready sweep document."""
    try:
        return suggestions.suggest_for_sweep(db, sweep_id, n=n, rank=rank)
    except fits.UnknownSelection:
        raise NotFound("sweep", sweep_id) from None
    except suggestions.NoFit as error:
        raise Conflict(error.loc, str(error)) from None
