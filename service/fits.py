"""Scaling-law fits over stored runs: pick runs, tabulate them, fit Eq. 15, keep the result.

    request = FitRequest(sweep_id=3)               # 1 - success_rate over P, D, L (Eq. 15)
    stored = create_fit(db, settings, user, request)
    stored["fit"]["params"]["alpha_P"]             # {"value", "lo", "hi", "identified"}

`create_fit` fits at once. The API fits a large request off the request thread instead
(`service.fit_submission`): the same steps, `plan_fit` in the request and `compute_fit` on a fit
worker (`service.jobs.fit_worker`), which stores the result through `service.jobs.fit_queue`.

The table has one row per *succeeded* run of the selection (a sweep, a run filter, or both); runs
still queued or running, failed or cancelled are left out and counted in `selection`. Columns:

- the target: a metric of the run (its latest value), `success_rate` by default (what the evaluate
  stage stores, `hjepa_core.evaluation.metrics.summarize_episodes`);
- the factors, by name:
  `P`  parameters of the trained model, and
  `D`  trajectories it trained on: the `params` and `trajectories` metrics the train stage reports
       (`hjepa_core.scaling.FACTOR_METRICS`). Runs stored before the stage reported them fall back
       to the spec: P counted from the model config (`hjepa_core.models.parameter_count`, the same
       count), D as the prefix of the collection the fraction keeps (`prefix_count`, as the trainer);
  `L`  hierarchy levels built: model.levels, or 1 under ablations.no_level2;
  `C`  training compute: the total FLOPs of the run's training (the `flops_total` metric the train
       stage reports, `hjepa_core.compute`), so success can be fitted against compute as the
       Chinchilla analyses fit loss; a run trained before FLOPs were counted has no C (422, naming it);
  `spec.PATH`  a numeric field of the run's spec, e.g. `spec.model.stride`;
  any other name: a metric of the run;
- evaluation episodes (the `episodes` metric, else the spec's evaluation.episodes), from which the
  fitter weighs each run by its information (a rate over 500 episodes counts more than over 20).

Runs whose planner uses no world model (mpc, oracle, random) have no P, D or L; with any of those
factors they are left out, and counted. The fit, its plot (PNG) and the table are written to the
artifact store under `fit/{key}` (the key is the content hash of the request and the table), logged
to MLflow as a "fit" run in the experiment of every sweep whose runs it fitted (`log_to_mlflow`),
and stored as one row of `fits`. MLflow being
unreachable does not stop the fit: the row says so in `mlflow`. Bad input raises before anything is
written: UnknownSelection (404), NothingToFit (409), FitRequestError (422, with the field's `loc`).
Only succeeded fits are listed and are a sweep's latest fit; `get_fit` also shows queued, running
and failed ones (`fit_job_dict`).
"""

from __future__ import annotations

import functools
import math
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import sqlalchemy as sa
from pydantic import Field, field_validator, model_validator
from sqlalchemy.orm import Session

from hjepa_core.configs.base import StrictModel, canonical_json, content_hash
from hjepa_core.configs.planner import LEARNED_KINDS
from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.configs.sweep import field_path_error
from hjepa_core.scaling import (
    COMPUTE_FACTOR,
    EQ15_FACTORS,
    EQ15_TRANSFORM,
    FACTOR_METRICS,
    TARGET_TRANSFORMS,
    FitInputError,
    fit_scaling_law,
)
from hjepa_core.scaling.inputs import MAX_FACTORS, prepare_data
from service import reads
from service.db import Database
from service.tables import HASH_LENGTH, MAX_ID, NAME_LENGTH, ExperimentSpecRecord, Fit, Run, Sweep, User, fit_sweeps
from service.settings import Settings
from service.jobs.states import FitStatus, RunStatus
from service.sweep_experiments import RecordedExperiment, SweepExperiments, sweep_experiments
from workers.metric_names import SUCCESS_RATE, stored_name

SUCCESS_METRIC = SUCCESS_RATE  # summarize_episodes: share of episodes ending within the threshold
EPISODES_METRIC = "episodes"  # summarize_episodes: episodes evaluated
PARAMS_METRIC = FACTOR_METRICS["P"]  # P as the train stage reports it
TRAJECTORIES_METRIC = FACTOR_METRICS["D"]  # D as the train stage reports it
COMPUTE_METRIC = FACTOR_METRICS[COMPUTE_FACTOR]  # C: the training's total FLOPs, as the train stage reports them
SPEC_PREFIX = "spec."
MODEL_FACTORS = frozenset({*EQ15_FACTORS, COMPUTE_FACTOR})  # factors that only a learned world model has
EPISODES_COLUMN = "evaluation episodes"  # the weights column handed to the fitter (not a metric name)
RUN_ID_COLUMN = "run_id"

MAX_BOOTSTRAP = 10_000  # resamples one request may ask for
MAX_FIT_RUNS = 10_000  # runs one fit may use
MAX_FILTERS = 20
MAX_SHOWN = 5  # run ids quoted in an error message

FIT_KIND = "fit"  # artifact kind: fit/{key}
PLOT_FILE = "plot.png"
FIT_FILE = "fit.json"
FIT_KEY_LENGTH = 32
FIT_RUN_TAG = "hjepa.kind"


# -- errors --------------------------------------------------------------------------------------


class UnknownSelection(LookupError):
    """The request names a sweep that does not exist (404)."""


class NothingToFit(Exception):
    """Runs were selected but none has a result yet (409: try again when they finish)."""


class FitRequestError(ValueError):
    """The selected runs cannot be fitted as asked (422); `loc` names the request field."""

    def __init__(self, loc: tuple[str | int, ...], message: str):
        super().__init__(message)
        self.loc = loc


# -- the request ---------------------------------------------------------------------------------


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


# -- the table -----------------------------------------------------------------------------------


@dataclass
class RunTable:
    """The fitter's input: columns by name, one row per run, plus what was left out and why."""

    columns: dict[str, list[float]]
    run_ids: list[int]
    selection: dict[str, Any]
    sweep_ids: list[int]
    factors: list[str]  # the factors fitted: the request's, or those of P, D, L that vary

    def to_document(self) -> dict[str, Any]:
        """JSON for a queued fit's `pending_table` (its run ids are the row's `run_ids`)."""
        return {"columns": json_safe(self.columns), "selection": self.selection, "sweep_ids": self.sweep_ids,
                "factors": self.factors}

    @classmethod
    def from_document(cls, document: dict[str, Any], run_ids: list[int]) -> RunTable:
        factors = document.get("factors") or [c for c in document["columns"] if c in EQ15_FACTORS]
        return cls(document["columns"], list(run_ids), document["selection"], document["sweep_ids"], factors)


def select_runs(session: Session, request: FitRequest) -> RunTable:
    """The request's runs, tabulated (see the module doc). Raises before anything is written."""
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


def fitted_factors(request: FitRequest, columns: dict[str, list], selection: dict[str, Any]) -> list[str]:
    """The factors to fit, said in `selection["factors"]`. Asked for by name, each must vary over the
    runs: one that does not is a 422 that names the factors that would work. Left out, they are those
    of P, D and L that vary (a sweep over model size and data has one value of L)."""
    constant = {name: values[0] for name, values in columns.items()
                if name not in (RUN_ID_COLUMN, request.target, EPISODES_COLUMN) and len(set(values)) == 1}
    varying = [name for name in columns if name in (request.factors or EQ15_FACTORS) and name not in constant]
    runs = selection["used"]
    if request.factors is not None:
        for index, name in enumerate(request.factors):
            if name in constant:
                works = (f"--factors {','.join(varying)} would work (they vary over these runs), or leave "
                         "factors out to fit those of P, D, L that vary") if varying else (
                         "none of the factors asked for varies: select runs that differ in them")
                raise FitRequestError(("body", "factors", index),
                                      f"factor {name!r} does not vary: it is {_value(constant[name])} in every one "
                                      f"of the {runs} runs, so its exponent cannot be fitted; {works}")
        selection["factors"] = {"fitted": list(request.factors), "chosen": False, "constant": {}}
        return list(request.factors)
    if not varying:
        shown = ", ".join(f"{name} = {_value(value)}" for name, value in constant.items())
        raise FitRequestError(("body", "factors"), f"none of P, D, L varies over these {runs} runs ({shown} in "
                              "every one): there is nothing to fit; select runs that differ in model size, data or "
                              "levels, or name factors that vary")
    held = {name: value for name, value in constant.items() if name in EQ15_FACTORS}
    note = f"factors {', '.join(varying)}: those of P, D, L that vary over the {runs} runs" + (
        f" ({', '.join(f'{n} is {_value(v)} in every run' for n, v in held.items())}, so it is left out)"
        if held else "")
    selection["factors"] = {"fitted": varying, "chosen": True, "constant": held, "note": note}
    return varying


def _value(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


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


def tabulate(request: FitRequest, runs: Sequence[tuple[int, dict[str, Any], dict[str, float]]]) -> dict[str, list]:
    """Columns run_id, target, each factor and evaluation episodes for (run id, spec, metrics) rows."""
    missing = [run_id for run_id, _, metrics in runs if request.target not in metrics]
    if missing:
        known = sorted(set().union(*(m.keys() for _, _, m in runs)))
        raise FitRequestError(("body", "target"), f"target metric {request.target!r} is missing on {len(missing)} of "
                              f"{len(runs)} runs (ids {_shown(missing)}); the runs have metrics {known}")
    columns: dict[str, list] = {RUN_ID_COLUMN: [run_id for run_id, _, _ in runs],
                                request.target: [metrics[request.target] for _, _, metrics in runs]}
    for index, name in enumerate(request.factors):
        columns[name] = [factor_value(name, run_id, spec, metrics, index) for run_id, spec, metrics in runs]
    try:
        columns[EPISODES_COLUMN] = [episodes(spec, metrics) for _, spec, metrics in runs]
    except (KeyError, TypeError) as error:
        raise FitRequestError(("body",), f"a run's spec has no evaluation.episodes ({error})") from None
    return columns


def factor_value(name: str, run_id: int, spec: dict[str, Any], metrics: dict[str, float], index: int = 0) -> float:
    """One run's value of factor `name` (module doc)."""
    try:
        return _factor_value(name, run_id, spec, metrics, index)
    except (KeyError, TypeError, ValueError) as error:
        if isinstance(error, FitRequestError):
            raise
        raise FitRequestError(("body", "factors", index),
                              f"factor {name!r} cannot be read from run {run_id}'s spec: {error!r}") from None


def _factor_value(name: str, run_id: int, spec: dict[str, Any], metrics: dict[str, float], index: int) -> float:
    # P and D as the train stage reported them; from the spec only for runs stored before it did
    if name == "P":
        return metrics[PARAMS_METRIC] if PARAMS_METRIC in metrics else float(parameters(spec))
    if name == "D":
        return metrics[TRAJECTORIES_METRIC] if TRAJECTORIES_METRIC in metrics else float(trajectories_used(spec))
    if name == "L":
        return float(1 if spec["ablations"]["no_level2"] else spec["model"]["levels"])
    if name == COMPUTE_FACTOR:  # measured by the trainer only: no spec can say it
        if COMPUTE_METRIC not in metrics:
            raise FitRequestError(("body", "factors", index),
                                  f"factor 'C' (training FLOPs) is unknown for run {run_id}: it has no "
                                  f"{COMPUTE_METRIC!r} metric (trained before FLOPs were counted); leave it out "
                                  "or select runs that have it, e.g. runs.metric flops_total>0")
        return metrics[COMPUTE_METRIC]
    if name.startswith(SPEC_PREFIX):
        value: Any = spec
        for part in name.removeprefix(SPEC_PREFIX).split("."):
            value = value.get(part) if isinstance(value, dict) else None
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise FitRequestError(("body", "factors", index),
                                  f"factor {name!r} is not a number on run {run_id} (it is {value!r})")
        return float(value)
    if name not in metrics:
        raise FitRequestError(("body", "factors", index),
                              f"factor {name!r} is neither P, D, L, spec.PATH nor a metric of run {run_id} "
                              f"(its metrics: {sorted(metrics)})")
    return metrics[name]


def parameters(spec: dict[str, Any]) -> int:
    """P of the run's model, counted from its config (cached: many runs share a model)."""
    return _parameter_count(canonical_json(spec["model"]), canonical_json(spec["ablations"]))


@functools.lru_cache(maxsize=1024)
def _parameter_count(model_json: str, ablations_json: str) -> int:
    from hjepa_core.configs.model import AblationConfig, ModelConfig
    from hjepa_core.envs import STATE_DIM
    from hjepa_core.models import parameter_count

    model = ModelConfig.model_validate_json(model_json)
    if model.obs_mode == "state" and model.state_dim is None:  # the trainer takes it from the data: the env's
        model = model.model_copy(update={"state_dim": STATE_DIM})
    return parameter_count(model, AblationConfig.model_validate_json(ablations_json))


def trajectories_used(spec: dict[str, Any]) -> int:
    """D from the spec: the prefix of the collection the run's fraction keeps (what the trainer loads)."""
    from hjepa_core.data import prefix_count

    return prefix_count(spec["data"]["fraction"], spec["data"]["trajectories"])


def episodes(spec: dict[str, Any], metrics: dict[str, float]) -> float:
    return float(metrics.get(EPISODES_METRIC, spec["evaluation"]["episodes"]))


def _shown(ids: Sequence[int]) -> str:
    return ", ".join(map(str, ids[:MAX_SHOWN])) + (", ..." if len(ids) > MAX_SHOWN else "")


# -- fit, store, log ------------------------------------------------------------------------------


@dataclass(frozen=True)
class ComputedFit:
    """A fit done, ready to store: the fitter's result, the diagnostics, where its plot went."""

    result: dict[str, Any]
    diagnostics: dict[str, Any]
    plot_uri: str | None


def create_fit(db: Database, settings: Settings, user: User, request: FitRequest) -> dict[str, Any]:
    """Select, fit, plot, write the artifact, log to MLflow, store the row; the stored fit (fit_dict).
    An identical fit stored already is returned instead (`reused`)."""
    table = plan_fit(db, request)
    request = resolved(request, table)
    return stored_identical(db, request, table) or fit_and_store(db, settings, user, request, table)


def plan_fit(db: Database, request: FitRequest) -> RunTable:
    """The request's runs, tabulated (raises UnknownSelection, NothingToFit or FitRequestError)."""
    with db.read() as session:
        return select_runs(session, request)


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


def check_fittable(request: FitRequest, table: RunTable) -> None:
    """The fitter's own checks of its input (`prepare_data`, as `fit_scaling_law` runs them), without
    fitting: a fit that is queued would fail on them later; FitRequestError (422) now instead."""
    config = request.config
    try:
        prepare_data(table.columns, request.target, request.factors, transform=request.transform,
                     episodes=EPISODES_COLUMN, rate_floor=config.rate_floor, weighting=config.weighting,
                     min_residual_dof=config.min_residual_dof)
    except FitInputError as error:
        raise _input_error(error, table) from None


def _input_error(error: FitInputError, table: RunTable) -> FitRequestError:
    return FitRequestError(("body",), f"{error} ({table.selection['used']} succeeded runs of "
                                      f"{table.selection['matched']} selected)")


def compute_fit(settings: Settings, owner: str, request: FitRequest, table: RunTable,
                experiments: SweepExperiments) -> ComputedFit:
    """Fit, plot, write the artifact and log to MLflow: everything but the row (SQL only to find, or
    make, the sweeps' experiments). The artifact and the MLflow run are keyed by the content hash
    of the request and the table, so doing it again (a fit worker's retry) writes nothing twice."""
    from hjepa_core.scaling import plot_fit

    try:
        fit = fit_scaling_law(table.columns, request.target, request.factors, transform=request.transform,
                              episodes=EPISODES_COLUMN, config=request.config)
    except FitInputError as error:
        raise _input_error(error, table) from None
    result = json_safe(fit.to_dict())
    png = plot_fit(fit)
    request_doc = request.model_dump(mode="json")
    key = content_hash({"request": request_doc, "table": table.columns}, length=FIT_KEY_LENGTH)
    document = {"key": key, "request": request_doc, "fit": result, "run_ids": table.run_ids,
                "table": table.columns, "selection": table.selection}
    plot_uri, plot_note = write_artifact(settings, key, document, png)
    mlflow = log_to_mlflow(experiments, sweeps_of_fit(request, table), key, owner, request, result, png)
    diagnostics = {"key": key, "selection": table.selection, "table": table.columns, "mlflow": mlflow,
                   "plot": {"note": plot_note} if plot_note else {}}
    return ComputedFit(result, diagnostics, plot_uri)


def sweeps_of_fit(request: FitRequest, table: RunTable) -> list[int]:
    """The sweeps whose MLflow experiments get the fit: every sweep whose runs it fitted (the requested
    sweep first)."""
    first = [request.sweep_id] if request.sweep_id is not None else []
    return first + [s for s in table.sweep_ids if s not in first]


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


def json_safe(value: Any) -> Any:
    """JSON for every database: non-finite floats become None (PostgreSQL's JSONB refuses NaN)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_artifact(settings: Settings, key: str, document: dict[str, Any], png: bytes) -> tuple[str | None, str | None]:
    """Publish plot.png and fit.json under fit/{key}; (the plot's URI, None) or (None, why not)."""
    import json

    from workers.artifacts import ArtifactError, artifact_key, open_store

    try:
        store = open_store(settings.artifact_root)
        akey = artifact_key(FIT_KIND, key)
        if not store.exists(akey):  # the same request over the same table: the same artifact
            with store.writer(akey, meta={"stage": FIT_KIND}) as out:
                (out / PLOT_FILE).write_bytes(png)
                (out / FIT_FILE).write_text(json.dumps(json_safe(document), sort_keys=True, indent=1, default=str))
        return f"{store.uri_for(akey)}/{PLOT_FILE}", None
    except (OSError, ValueError, ArtifactError) as error:
        return None, f"plot not stored: the artifact root {settings.artifact_root!r} refused it ({error})"


def log_to_mlflow(experiments: SweepExperiments, sweep_ids: Sequence[int], key: str, owner: str,
                  request: FitRequest, result: dict[str, Any], png: bytes) -> dict[str, Any]:
    """The fit as one "fit" run in the service's fits-and-reports experiment (not in the sweeps' own,
    whose runs tables list their runs only), tagged with every sweep whose runs it fitted
    (`workers.tracking.sweep_tags`: each sweep's experiment links to its fits there): the request as
    params, the estimates and diagnostics as `fit/...` metrics, fit.json and plot.png as artifacts,
    the owner as its user and the first sweep's study as a tag. Never raises: an unreachable server
    gives {"logged": False, "error": ...}."""
    uri = experiments.tracking_uri
    try:
        studies = [experiments.of(sweep_id).study for sweep_id in sweep_ids]  # each sweep's experiment made too
        run = _log_fit_run(uri, list(sweep_ids), experiments.fits_experiment(), next(filter(None, studies), None),
                           key, owner, request, result, png)
    except Exception as error:  # noqa: BLE001 - MLflow down must not lose the fit
        return {"logged": False, "tracking_uri": uri, "error": f"MLflow unreachable: {type(error).__name__}: "
                                                              f"{str(error)[:300]}"}
    return {"logged": True, "tracking_uri": uri, **run}


def _log_fit_run(uri: str, sweep_ids: list[int], experiment: RecordedExperiment, study: str | None, key: str,
                 owner: str, request: FitRequest, result: dict[str, Any], png: bytes) -> dict[str, Any]:
    from mlflow.entities import Metric

    from workers.metric_names import FIT
    from workers.tracking import (
        NOTE_TAG,
        STUDY_TAG,
        USER_TAG,
        client_for,
        code_version,
        ensure_run,
        fail_fast_http,
        flatten_params,
        log_params_once,
        sweep_tags,
    )

    fail_fast_http()
    client = client_for(uri)
    tags = {"sweep": ",".join(map(str, sweep_ids)), "owner": owner, USER_TAG: owner, "spec_hash": key,
            "seed": request.config.seed, "code_version": code_version(), FIT_RUN_TAG: FIT_KIND,
            NOTE_TAG: fit_note(request, result), **sweep_tags(sweep_ids)}
    tags |= {STUDY_TAG: study} if study else {}
    sweeps = ", ".join(map(str, sweep_ids))
    run_id = ensure_run(client, experiment.id, f"fit-{key}", tags,
                        run_name=f"fit {request.transform.replace('x', request.target)} ~ {' + '.join(request.factors)}"
                                 f" (sweep{'s' if len(sweep_ids) > 1 else ''} {sweeps})")
    log_params_once(client, run_id, flatten_params(request.model_dump(mode="json")))
    now = int(time.time() * 1000)
    values = {name: est["value"] for name, est in result["params"].items()}
    values |= {name: result[name] for name in ("r2", "r2_unweighted", "rmse", "loo_rmse", "n_points")}
    client.log_batch(run_id, metrics=[Metric(FIT + k, float(v), now, 0) for k, v in values.items() if v is not None])
    client.log_dict(run_id, result, FIT_FILE)
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / PLOT_FILE).write_bytes(png)
        client.log_artifact(run_id, str(Path(tmp) / PLOT_FILE))
    client.set_terminated(run_id, status="FINISHED")
    return {"experiment_id": experiment.id, "experiment": experiment.name, "run_id": run_id, "sweep_ids": sweep_ids}


def fit_note(request: FitRequest, result: dict[str, Any]) -> str:
    """The fit run's description: what was fitted over which runs, and the exponents."""
    params = result.get("params", {})
    shown = ", ".join(f"{name} = {est['value']:.3g}" if est.get("identified") and est.get("value") is not None
                      else f"{name} not identified" for name, est in params.items() if name.startswith("alpha_"))
    return (f"Eq. 15 fit of {request.transform.replace('x', request.target)} over factors "
            f"{', '.join(request.factors)} ({result.get('n_points', '?')} runs). {shown}.")
