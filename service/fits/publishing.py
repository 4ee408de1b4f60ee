"""A fit published: fitted and plotted, its plot and table written to the artifact store under
`fit/{key}`, and logged to MLflow as a "fit" run. Keyed by the content hash of the request and the
table, so publishing again (a fit worker's retry) writes nothing twice."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hjepa_core.configs.base import content_hash
from service.fits.computation import RunTable, fit_table, json_safe
from service.fits.request import FitRequest
from service.settings import Settings
from service.sweep_experiments import RecordedExperiment, SweepExperiments

FIT_KIND = "fit"  # artifact kind: fit/{key}
PLOT_FILE = "plot.png"
FIT_FILE = "fit.json"
FIT_KEY_LENGTH = 32
FIT_RUN_TAG = "hjepa.kind"


@dataclass(frozen=True)
class ComputedFit:
    """A fit done, ready to store: the fitter's result, the diagnostics, where its plot went."""

    result: dict[str, Any]
    diagnostics: dict[str, Any]
    plot_uri: str | None


def compute_fit(settings: Settings, owner: str, request: FitRequest, table: RunTable,
                experiments: SweepExperiments) -> ComputedFit:
    """Fit, plot, write the artifact and log to MLflow: everything but the row (SQL only to find, or
    make, the sweeps' experiments). The artifact and the MLflow run are keyed by the content hash
    of the request and the table, so doing it again (a fit worker's retry) writes nothing twice."""
    from hjepa_core.scaling import plot_fit

    fit = fit_table(request, table)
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
