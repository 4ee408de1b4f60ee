"""The states of jobs and runs, and which of them are final.

A job waits `blocked` until every dependency succeeded, is then `queued`, `leased` by a
worker (which heartbeats it to `running`), and ends `succeeded`, `failed` (attempts
exhausted or not retryable), `cancelled`, or `upstream_failed` (a dependency failed, so it
never ran). A lease that is not renewed expires and the job returns to `queued`.
A run's status summarises the jobs it needs.

A fit too large to answer inside its request (`service.fit_submission`) is `queued`, then
`running` on a fit worker (`service.jobs.fit_worker`) under a lease, and ends `succeeded` or
`failed`; a fit answered at once is stored `succeeded`.
"""

from __future__ import annotations

from enum import StrEnum

from hjepa_core.configs.stages import STAGES


# The stages are the experiment's (`ExperimentSpec.stage_specs`); the enum only gives SQL and the API
# a type for them, in their order.
Stage = StrEnum("Stage", [(name, name) for name in STAGES], module=__name__)


class JobStatus(StrEnum):
    blocked = "blocked"
    queued = "queued"
    leased = "leased"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"
    upstream_failed = "upstream_failed"


class RunStatus(StrEnum):
    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"


class FitStatus(StrEnum):
    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"


JOB_WAITING = frozenset({JobStatus.blocked, JobStatus.queued})
JOB_ACTIVE = frozenset({JobStatus.leased, JobStatus.running})
JOB_LIVE = JOB_WAITING | JOB_ACTIVE
JOB_FAILED = frozenset({JobStatus.failed, JobStatus.upstream_failed})
JOB_FINAL = frozenset({JobStatus.succeeded, JobStatus.cancelled}) | JOB_FAILED

RUN_LIVE = frozenset({RunStatus.queued, RunStatus.running})
RUN_FINAL = frozenset({RunStatus.succeeded, RunStatus.failed, RunStatus.cancelled})
FIT_PENDING = frozenset({FitStatus.queued, FitStatus.running})


def run_status(job_statuses: list[JobStatus], cancelled: bool) -> RunStatus:
    """A run cancelled by its owner is cancelled; otherwise a failed job fails it, a cancelled
    job (cancelled directly) cancels it, and it is done when every job succeeded."""
    if cancelled:
        return RunStatus.cancelled
    if any(s in JOB_FAILED for s in job_statuses):
        return RunStatus.failed
    if JobStatus.cancelled in job_statuses:
        return RunStatus.cancelled
    if job_statuses and all(s == JobStatus.succeeded for s in job_statuses):
        return RunStatus.succeeded
    if any(s in JOB_ACTIVE or s == JobStatus.succeeded for s in job_statuses):
        return RunStatus.running
    return RunStatus.queued
