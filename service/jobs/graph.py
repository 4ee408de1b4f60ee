"""State changes that ripple through the job graph, inside the caller's write transaction.

- `promote_ready`: a blocked job whose dependencies all succeeded becomes queued.
- `fail_dependants`: the (transitive) dependants of a failed job become upstream_failed
  instead of waiting forever.
- `cancel_jobs`: a cancelled job takes its waiting dependants with it.
- `revive_jobs`: failed, upstream-failed or cancelled jobs start over (retry, resubmission).
- `refresh_runs` (`start_runs` when jobs were just leased): a run's status follows its jobs.

Lock order (PostgreSQL): job rows before run rows, each in id order. Dependencies are
inserted before their dependants, so they have lower ids.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Collection, Iterable
from datetime import datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session

from service.tables import Job, Run, RunJob, job_dependencies, utcnow
from service.jobs.states import JOB_FINAL, JOB_LIVE, JobStatus, RunStatus, run_status

CHUNK = 500  # ids per IN (...) list, well under SQLite's bound-parameter limit
_runs, _jobs, _run_jobs, _deps = Run.__table__, Job.__table__, RunJob.__table__, job_dependencies
_run_ids = sa.bindparam("run_ids", expanding=True)
# Built once: claiming and completing jobs run these (service.jobs.queue_sql says why that matters). Through
# `session.execute`, not its connection, except on the claim path: callers may hold unflushed ORM changes.
START_RUNS = (sa.update(_runs).where(_runs.c.id.in_(_run_ids), _runs.c.status == RunStatus.queued,
                                     _runs.c.cancelled.is_(False))
              .values(status=RunStatus.running, updated_at=sa.bindparam("now")))
SET_RUN_STATUS = (sa.update(_runs).where(_runs.c.id.in_(_run_ids))
                  .values(status=sa.bindparam("new_status"), updated_at=sa.bindparam("now")))
LOCK_RUNS = sa.select(_runs.c.id).where(_runs.c.id.in_(_run_ids)).order_by(_runs.c.id).with_for_update()
# (run id, cancelled, run status, job status), one row per job of each run: add the runs' filter
_STATUS_ROWS = (sa.select(_runs.c.id, _runs.c.cancelled, _runs.c.status, _jobs.c.status)
                .join(_run_jobs, _run_jobs.c.run_id == _runs.c.id).join(_jobs, _jobs.c.id == _run_jobs.c.job_id))
STATUS_ROWS_OF_JOBS = _STATUS_ROWS.where(_runs.c.id.in_(
    sa.select(_run_jobs.c.run_id).where(_run_jobs.c.job_id.in_(sa.bindparam("job_ids", expanding=True)))))
_dep, _upstream = _deps.alias("dep"), _jobs.alias("upstream")
_UNMET = sa.exists(sa.select(_dep.c.job_id).join(_upstream, _upstream.c.id == _dep.c.depends_on_id)
                   .where(_dep.c.job_id == _jobs.c.id, _upstream.c.status != JobStatus.succeeded))


def _promote(candidates: Any) -> sa.Update:
    """blocked -> queued for the `candidates` (ids) whose dependencies have all succeeded."""
    return (sa.update(_jobs).where(_jobs.c.id.in_(candidates), _jobs.c.status == JobStatus.blocked, ~_UNMET)
            .values(status=JobStatus.queued, updated_at=sa.bindparam("now")))


PROMOTE_READY = _promote(sa.bindparam("job_ids", expanding=True))
# The direct dependants of `job_id` that waited only for it
RELEASE_DEPENDANTS = _promote(sa.select(_deps.c.job_id).where(_deps.c.depends_on_id == sa.bindparam("job_id")))


def chunks(ids: Iterable[int], size: int = CHUNK) -> Iterable[list[int]]:
    ids = sorted(set(ids))
    for start in range(0, len(ids), size):
        yield ids[start:start + size]


def dependants(session: Session, job_ids: Collection[int]) -> set[int]:
    """Every job that (transitively) depends on one of `job_ids`."""
    found: set[int] = set()
    frontier = set(job_ids)
    while frontier:
        step: set[int] = set()
        for part in chunks(frontier):
            step |= set(session.scalars(sa.select(job_dependencies.c.job_id)
                                        .where(job_dependencies.c.depends_on_id.in_(part))))
        frontier = step - found
        found |= step
    return found


def promote_ready(session: Session, job_ids: Collection[int]) -> None:
    """blocked -> queued for those of `job_ids` whose dependencies have all succeeded."""
    now = utcnow()
    for part in chunks(job_ids):
        session.execute(PROMOTE_READY, {"job_ids": part, "now": now})


def release_dependants(session: Session, job_id: int, now: datetime) -> None:
    """After `job_id` succeeded: queue the dependants that now have everything they need."""
    session.execute(RELEASE_DEPENDANTS, {"job_id": job_id, "now": now})


def _set_status(session: Session, job_ids: Collection[int], status: JobStatus, only: Collection[JobStatus],
                now: datetime, error: str | None = None) -> list[int]:
    changed: list[int] = []
    for part in chunks(job_ids):
        ids = session.scalars(sa.select(Job.id).where(Job.id.in_(part), Job.status.in_(only))
                              .order_by(Job.id).with_for_update()).all()
        if ids:
            session.execute(sa.update(Job).where(Job.id.in_(ids))
                            .values(status=status, finished_at=now, updated_at=now, worker_id=None,
                                    lease_expires_at=None, **({"error": error} if error else {}))
                            .execution_options(synchronize_session=False))
            changed += ids
    return changed


def fail_dependants(session: Session, job_id: int, now: datetime) -> list[int]:
    """Mark what waits on failed `job_id` upstream_failed (it can never run)."""
    waiting = dependants(session, [job_id])
    return _set_status(session, waiting, JobStatus.upstream_failed, JOB_LIVE, now,
                       error=f"dependency job {job_id} failed")


def cancel_jobs(session: Session, job_ids: Collection[int], now: datetime) -> list[int]:
    """Cancel live jobs and everything live that depends on them; returns the ids cancelled."""
    targets = set(job_ids) | dependants(session, job_ids)
    return _set_status(session, targets, JobStatus.cancelled, JOB_LIVE, now)


def revive_jobs(session: Session, job_ids: Collection[int], now: datetime) -> list[int]:
    """Failed / upstream-failed / cancelled jobs start over with fresh attempts."""
    revived: list[int] = []
    for part in chunks(job_ids):
        ids = session.scalars(sa.select(Job.id).where(Job.id.in_(part), Job.status.in_(JOB_FINAL - {JobStatus.succeeded}))
                              .order_by(Job.id).with_for_update()).all()
        if ids:
            session.execute(sa.update(Job).where(Job.id.in_(ids))
                            .values(status=JobStatus.blocked, attempts=0, not_before=None, error=None,
                                    finished_at=None, updated_at=now)
                            .execution_options(synchronize_session=False))
            revived += ids
    promote_ready(session, revived)
    return revived


def start_runs(connection: sa.Connection, run_ids: Collection[int], now: datetime) -> None:
    """`refresh_runs` for the runs of jobs that just became active, in one statement per chunk:
    the only status this can change is queued -> running."""
    for part in chunks(run_ids):
        connection.execute(START_RUNS, {"run_ids": part, "now": now})


def _apply_run_statuses(session: Session, rows, now: datetime) -> dict[int, RunStatus]:
    """Rows of (run id, cancelled, run status, job status): update runs whose status changed."""
    jobs: dict[int, list[JobStatus]] = defaultdict(list)
    current: dict[int, tuple[bool, RunStatus]] = {}
    for run_id, cancelled, status, job_status in rows:
        jobs[run_id].append(job_status)
        current[run_id] = (cancelled, status)
    changed = {run_id: new for run_id, (cancelled, status) in current.items()
               if (new := run_status(jobs[run_id], cancelled)) != status}
    if len(changed) > 1:  # lock in id order, so concurrent refreshes never deadlock
        session.execute(LOCK_RUNS, {"run_ids": sorted(changed)})
    by_status: dict[RunStatus, list[int]] = defaultdict(list)
    for run_id, status in changed.items():
        by_status[status].append(run_id)
    for status, ids in by_status.items():
        session.execute(SET_RUN_STATUS, {"run_ids": ids, "new_status": status, "now": now})
    return changed


def _status_rows(session: Session, run_filter: sa.ColumnElement[bool]):
    return session.execute(_STATUS_ROWS.where(run_filter)).all()


def refresh_runs(session: Session, run_ids: Collection[int], now: datetime | None = None) -> dict[int, RunStatus]:
    """Recompute the status of `run_ids` from their jobs; returns the runs that changed."""
    now = now or utcnow()
    changed: dict[int, RunStatus] = {}
    for part in chunks(run_ids):
        changed |= _apply_run_statuses(session, _status_rows(session, Run.id.in_(part)), now)
    return changed


def refresh_runs_of_jobs(session: Session, job_ids: Collection[int], now: datetime | None = None) -> dict[int, RunStatus]:
    """`refresh_runs` for every run that needs one of `job_ids`."""
    now = now or utcnow()
    changed: dict[int, RunStatus] = {}
    for part in chunks(job_ids):
        rows = session.execute(STATUS_ROWS_OF_JOBS, {"job_ids": part}).all()
        changed |= _apply_run_statuses(session, rows, now)
    return changed
