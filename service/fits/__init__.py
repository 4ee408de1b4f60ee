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

The package, in the order a fit goes through it:

- `request`: the request schema (`FitRequest`, `RunSelection`) and the errors bad input raises;
- `selection`: the request's runs found in SQL and tabulated (`select_runs`, `plan_fit`);
- `computation`: each run's factors, which of them vary, and the fit itself (`tabulate`,
  `factor_value`, `fit_table`); no SQL, no MLflow;
- `publishing`: the fit's plot and table in the artifact store, its MLflow run (`compute_fit`);
- `stored`: fits as rows of `fits`, stored and read back (`create_fit`, `fit_dict`, `list_fits`).
"""

from __future__ import annotations

from service.fits.request import (
    MAX_BOOTSTRAP,
    MAX_FILTERS,
    SPEC_PREFIX,
    SUCCESS_METRIC,
    FitRequest,
    FitRequestError,
    NothingToFit,
    RunSelection,
    UnknownSelection,
)
from service.fits.computation import (
    COMPUTE_METRIC,
    EPISODES_COLUMN,
    EPISODES_METRIC,
    MAX_SHOWN,
    MODEL_FACTORS,
    PARAMS_METRIC,
    RUN_ID_COLUMN,
    TRAJECTORIES_METRIC,
    RunTable,
    check_fittable,
    episodes,
    factor_value,
    fit_table,
    fitted_factors,
    json_safe,
    parameters,
    tabulate,
    trajectories_used,
)
from service.fits.selection import (
    MAX_FIT_RUNS,
    plan_fit,
    resolved,
    select_runs,
)
from service.fits.publishing import (
    FIT_FILE,
    FIT_KEY_LENGTH,
    FIT_KIND,
    FIT_RUN_TAG,
    PLOT_FILE,
    ComputedFit,
    compute_fit,
    fit_note,
    log_to_mlflow,
    sweeps_of_fit,
    write_artifact,
)
from service.fits.stored import (
    create_fit,
    fit_and_store,
    fit_dict,
    fit_identity,
    fit_job_dict,
    fit_sweep_ids,
    get_fit,
    latest_sweep_fit,
    list_fits,
    of_sweep,
    record_fit_sweeps,
    result_columns,
    stored_identical,
)

__all__ = [
    "COMPUTE_METRIC",
    "ComputedFit",
    "EPISODES_COLUMN",
    "EPISODES_METRIC",
    "FIT_FILE",
    "FIT_KEY_LENGTH",
    "FIT_KIND",
    "FIT_RUN_TAG",
    "FitRequest",
    "FitRequestError",
    "MAX_BOOTSTRAP",
    "MAX_FILTERS",
    "MAX_FIT_RUNS",
    "MAX_SHOWN",
    "MODEL_FACTORS",
    "NothingToFit",
    "PARAMS_METRIC",
    "PLOT_FILE",
    "RUN_ID_COLUMN",
    "RunSelection",
    "RunTable",
    "SPEC_PREFIX",
    "SUCCESS_METRIC",
    "TRAJECTORIES_METRIC",
    "UnknownSelection",
    "check_fittable",
    "compute_fit",
    "create_fit",
    "episodes",
    "factor_value",
    "fit_and_store",
    "fit_dict",
    "fit_identity",
    "fit_job_dict",
    "fit_note",
    "fit_sweep_ids",
    "fit_table",
    "fitted_factors",
    "get_fit",
    "json_safe",
    "latest_sweep_fit",
    "list_fits",
    "log_to_mlflow",
    "of_sweep",
    "parameters",
    "plan_fit",
    "record_fit_sweeps",
    "resolved",
    "result_columns",
    "select_runs",
    "stored_identical",
    "sweeps_of_fit",
    "tabulate",
    "trajectories_used",
    "write_artifact",
]
