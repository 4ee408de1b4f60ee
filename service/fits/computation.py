"""A fit's computation: each run's factors (P, D, L, C, spec fields, metrics) tabulated, which factors
vary, and Eq. 15 fitted over the table. No SQL and no MLflow: the table comes from `selection`, the
result goes to `publishing` and `stored`."""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from hjepa_core.configs.base import canonical_json
from hjepa_core.scaling import COMPUTE_FACTOR, EQ15_FACTORS, FACTOR_METRICS, FitInputError, ScalingFit, fit_scaling_law
from hjepa_core.scaling.inputs import prepare_data
from service.fits.request import SPEC_PREFIX, FitRequest, FitRequestError

EPISODES_METRIC = "episodes"  # summarize_episodes: episodes evaluated
PARAMS_METRIC = FACTOR_METRICS["P"]  # P as the train stage reports it
TRAJECTORIES_METRIC = FACTOR_METRICS["D"]  # D as the train stage reports it
COMPUTE_METRIC = FACTOR_METRICS[COMPUTE_FACTOR]  # C: the training's total FLOPs, as the train stage reports them
MODEL_FACTORS = frozenset({*EQ15_FACTORS, COMPUTE_FACTOR})  # factors that only a learned world model has
EPISODES_COLUMN = "evaluation episodes"  # the weights column handed to the fitter (not a metric name)
RUN_ID_COLUMN = "run_id"
MAX_SHOWN = 5  # run ids quoted in an error message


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
    """One run's value of factor `name` (the factors in `service.fits`'s doc)."""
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


def fit_table(request: FitRequest, table: RunTable) -> ScalingFit:
    """The request's law fitted over the table (Eq. 15 by default); FitRequestError (422) for a table
    the fitter refuses."""
    try:
        return fit_scaling_law(table.columns, request.target, request.factors, transform=request.transform,
                               episodes=EPISODES_COLUMN, config=request.config)
    except FitInputError as error:
        raise _input_error(error, table) from None


def _input_error(error: FitInputError, table: RunTable) -> FitRequestError:
    return FitRequestError(("body",), f"{error} ({table.selection['used']} succeeded runs of "
                                      f"{table.selection['matched']} selected)")


def json_safe(value: Any) -> Any:
    """JSON for every database: non-finite floats become None (PostgreSQL's JSONB refuses NaN)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
