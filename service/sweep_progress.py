"""How far sweeps have got, as the demo and the service benchmark poll it while their jobs run."""

from __future__ import annotations

import functools
from collections import defaultdict
from collections.abc import Sequence
from typing import Any

import sqlalchemy as sa

from service.db import Database
from service.jobs.states import JOB_ACTIVE, JOB_FAILED, RUN_LIVE, JobStatus
from service.tables import Job, Run, RunJob


def _needed_jobs(sweep_ids: Sequence[int]) -> Any:
    """The ids of the distinct jobs the sweeps' runs need (a subquery)."""
    return sa.select(RunJob.job_id).join(Run, Run.id == RunJob.run_id).where(Run.sweep_id.in_(list(sweep_ids)))


def stage_progress(db: Database, sweep_ids: Sequence[int]) -> dict[str, dict[str, int]]:
    """Per stage: distinct jobs the sweeps need, how many are done, running and failed."""
    needed = _needed_jobs(sweep_ids)
    counts: dict[str, dict[str, int]] = defaultdict(lambda: {"total": 0, "done": 0, "running": 0, "failed": 0})
    with db.read() as session:
        for stage, status, n in session.execute(sa.select(Job.stage, Job.status, sa.func.count())
                                                .where(Job.id.in_(needed)).group_by(Job.stage, Job.status)):
            entry = counts[str(stage)]
            entry["total"] += n
            entry["done"] += n if status == JobStatus.succeeded else 0
            entry["running"] += n if status in JOB_ACTIVE else 0
            entry["failed"] += n if status in JOB_FAILED or status == JobStatus.cancelled else 0
    return counts


def job_statuses(db: Database, sweep_ids: Sequence[int]) -> dict[str, int]:
    """How many of the distinct jobs the sweeps need are in each status."""
    query = (sa.select(Job.status, sa.func.count()).where(Job.id.in_(_needed_jobs(sweep_ids))).group_by(Job.status))
    with db.read() as session:
        return {str(status): n for status, n in session.execute(query).all()}


@functools.cache
def _live_runs_query() -> Any:
    return (sa.select(sa.func.count()).select_from(Run)
            .where(Run.sweep_id.in_(sa.bindparam("sweep_ids", expanding=True)), Run.status.in_(RUN_LIVE)))


def runs_live(db: Database, sweep_ids: Sequence[int]) -> int:
    """How many of the sweeps' runs are not final yet. Polled beside the running jobs, so it is one
    prebuilt statement on a bare connection: a session and a freshly built query would cost several
    times the CPU on every poll."""
    with db.engine.connect() as connection:
        return connection.execute(_live_runs_query(), {"sweep_ids": list(sweep_ids)}).scalar() or 0
