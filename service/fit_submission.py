"""A fit asked for through the API: answered in its request, or queued as a job (fits as jobs).

    submitted = submit_fit(db, settings, user, request, respond_async=False)
    submitted.queued      # False: submitted.fit is the stored fit (201)
                          # True: a queued fit (202); GET /fits/{id} until it succeeded or failed

The size rule: a fit costs about (1 + bootstrap resamples + the runs, under leave-one-out) refits,
each over the runs fitted, a `huber-log` refit counting as OBJECTIVE_WORK["huber-log"] `wls` ones
(`fit_work`). Up to `settings.fit_sync_max_work` it runs inside the
request, as before; above it, or whenever the client prefers (`Prefer: respond-async`), it is queued
and a fit worker runs it (`service.jobs.fit_worker`). Both ways the runs are selected and checked in
the request, so bad input is a 4xx at once, never a failed job.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from hjepa_core.configs.scaling import ScalingFitConfig
from service import fits
from service.db import Database
from service.jobs.fit_queue import FitQueue
from service.settings import Settings
from service.tables import User


# What one refit of each objective costs, in wls refits: huber-log's refit is a batched L-BFGS search
# from several starts, heavier than wls's variable-projection solve, so it weighs more in the size
# rule. The ratio is the measured one of the two objectives' default fits (docs/fitting.md, "Which
# objective").
OBJECTIVE_WORK: dict[str, float] = {"wls": 1.0, "huber-log": 5.2}


@dataclass(frozen=True)
class Submitted:
    fit: dict[str, Any]  # the stored fit (fits.fit_dict), or the queued one (fits.fit_job_dict)
    queued: bool


def fit_work(config: ScalingFitConfig, runs: int) -> int:
    """The fit's cost in wls refits x runs: the full-data fit, one refit per bootstrap resample and,
    under leave-one-out, one per run, each over (about) all `runs`, weighted by the objective's cost
    per refit (OBJECTIVE_WORK)."""
    refits = 1 + config.n_bootstrap + (runs if config.leave_one_out else 0)
    return math.ceil(refits * runs * OBJECTIVE_WORK[config.objective])


def runs_as_job(settings: Settings, config: ScalingFitConfig, runs: int, respond_async: bool = False) -> bool:
    return respond_async or fit_work(config, runs) > settings.fit_sync_max_work


def submit_fit(db: Database, settings: Settings, user: User, request: fits.FitRequest,
               respond_async: bool = False) -> Submitted:
    """Plan the fit (raises UnknownSelection, NothingToFit, FitRequestError), then fit it now or queue it;
    an identical fit already stored (or queued) is returned as it is (`reused`), not stored twice."""
    table = fits.plan_fit(db, request)
    request = fits.resolved(request, table)
    identical = fits.stored_identical(db, request, table)
    if identical is not None:
        return Submitted(identical, queued=identical["status"] != "succeeded")
    if not runs_as_job(settings, request.config, table.selection["used"], respond_async):
        return Submitted(fits.fit_and_store(db, settings, user, request, table), queued=False)
    fits.check_fittable(request, table)
    return Submitted(FitQueue(db, settings).enqueue(user, request, table), queued=True)
