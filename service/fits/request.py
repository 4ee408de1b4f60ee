"""A fit's request: which runs, the target, the factors, the fitter's settings; and the errors a fit
answers bad input with (raised before anything is written)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from hjepa_core.configs.base import StrictModel
from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.configs.sweep import field_path_error
from hjepa_core.scaling import EQ15_TRANSFORM, TARGET_TRANSFORMS
from hjepa_core.scaling.inputs import MAX_FACTORS
from service import reads
from service.tables import MAX_ID, NAME_LENGTH
from workers.metric_names import SUCCESS_RATE, stored_name

SUCCESS_METRIC = SUCCESS_RATE  # summarize_episodes: share of episodes ending within the threshold
SPEC_PREFIX = "spec."
MAX_BOOTSTRAP = 10_000  # resamples one request may ask for
MAX_FILTERS = 20


class UnknownSelection(LookupError):
    """The request names a sweep that does not exist (404)."""


class NothingToFit(Exception):
    """Runs were selected but none has a result yet (409: try again when they finish)."""


class FitRequestError(ValueError):
    """The selected runs cannot be fitted as asked (422); `loc` names the request field."""

    def __init__(self, loc: tuple[str | int, ...], message: str):
        super().__init__(message)
        self.loc = loc


class RunSelection(StrictModel):
    """Runs picked by their fields, as `GET /runs` filters them; every condition must hold."""

    owner: str | None = Field(None, min_length=1, max_length=64, description="the member who submitted the run")
    sweep_ids: list[Annotated[int, Field(ge=1, le=MAX_ID)]] = Field(
        default_factory=list, max_length=MAX_FILTERS, description="runs of any of these sweeps")
    spec: list[str] = Field(default_factory=list, max_length=MAX_FILTERS,
                            description="PATH=VALUE on the run's spec, e.g. model.preset=nano")
    metric: list[str] = Field(default_factory=list, max_length=MAX_FILTERS, description=reads.METRIC_FILTER_HELP,
                              json_schema_extra={"items": {"type": "string", "pattern": reads.METRIC_FILTER_PATTERN}})


class FitRequest(StrictModel):
    """What to fit: which runs (a sweep, a run filter, or both), the target metric, the factors."""

    sweep_id: int | None = Field(None, ge=1, le=MAX_ID, description="fit this sweep's runs")
    runs: RunSelection | None = Field(None, description="fit the runs matching these filters")
    target: str = Field(SUCCESS_METRIC, min_length=1, max_length=NAME_LENGTH, description="metric fitted")
    transform: Literal[tuple(TARGET_TRANSFORMS)] = Field(
        EQ15_TRANSFORM, description="y = transform(target); Eq. 15 fits 1 - success")
    factors: list[str] | None = Field(
        None, min_length=1, max_length=MAX_FACTORS,
        description="P, D, L, C (training FLOPs), spec.PATH (a numeric spec field) or a metric name. Left out: "
                    "those of P, D and L that vary over the selected runs (the answer's `selection.factors` "
                    "says which were taken and which were constant)")
    name: str = Field("", max_length=NAME_LENGTH)
    config: ScalingFitConfig = Field(default_factory=ScalingFitConfig,
                                     description="bootstrap resamples, seed, confidence, search settings")

    @model_validator(mode="after")
    def _selects_runs(self) -> FitRequest:
        if self.sweep_id is None and self.runs is None:
            raise ValueError("give sweep_id, runs (a run filter) or both")
        return self

    @field_validator("target")
    @classmethod
    def _stored_target(cls, target: str) -> str:
        """A metric named as MLflow shows it (`eval/success_rate`) is the stored one (`success_rate`)."""
        return stored_name(target)

    @field_validator("factors")
    @classmethod
    def _known_factors(cls, factors: list[str] | None) -> list[str] | None:
        if factors is None:
            return None
        factors = [name if name.startswith(SPEC_PREFIX) else stored_name(name) for name in factors]
        for name in factors:
            if not name or len(name) > NAME_LENGTH:
                raise ValueError(f"factor names are 1 to {NAME_LENGTH} characters, got {name!r}")
            if name.startswith(SPEC_PREFIX):
                problem = field_path_error(name.removeprefix(SPEC_PREFIX))
                if problem:
                    raise ValueError(f"factor {name!r}: {problem}")
        return factors

    @field_validator("config")
    @classmethod
    def _bounded_work(cls, config: ScalingFitConfig) -> ScalingFitConfig:
        if config.n_bootstrap > MAX_BOOTSTRAP:
            raise ValueError(f"n_bootstrap: at most {MAX_BOOTSTRAP} resamples per request, got {config.n_bootstrap}")
        return config
