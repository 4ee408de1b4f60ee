"""The durable queue of large fits (fits as jobs): the `fits` rows themselves, queued by the API and
leased by fit workers (`service.jobs.fit_worker`). Every SQL statement of a queued fit's life runs here.

    queue = FitQueue(db, settings)
    queue.enqueue(user, request, table)                # the API: a queued row (answered 202)
    claimed = queue.claim("fit-worker-1")              # a worker: the oldest queued fit, leased; or None
    queue.heartbeat(claimed.id, "fit-worker-1")        # every lease/3 seconds while it fits
    queue.complete(claimed.id, "fit-worker-1", computed)   # or queue.fail(claimed.id, "fit-worker-1", error)
    queue.requeue_expired()                            # fits of workers that stopped heartbeating

A queued row holds the request (`spec`), the runs it selected (`run_ids`) and their table
(`pending_table`), validated in the request, so a worker fits exactly what was asked for and checked.
The result columns stay NULL until `complete` writes them with the status, in one transaction;
`fail` writes only the status and the error. Either clears the pending table.

Claiming takes the oldest queued fit with `SELECT ... FOR UPDATE SKIP LOCKED` on PostgreSQL, so
workers in several processes never wait on or receive the same fit; on SQLite the write
transaction (`BEGIN IMMEDIATE`) makes the claim a single-writer critical section. A lease that is
not renewed (the worker's process died) expires: the fit goes back to the queue, or fails once it
has had `max_attempts` attempts. Lease and attempts are the job queue's settings (`lease_seconds`,
`max_attempts`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session

from service import fits
from service.db import Database
from service.jobs.states import FitStatus
from service.settings import Settings
from service.tables import Fit, Sweep, User, utcnow

ERROR_CHARS = 4_000  # of a failure's message, kept in the row


@dataclass(frozen=True)
class ClaimedFit:
    """What a worker needs to run one leased fit (the stored request and table, as JSON)."""

    id: int
    owner: str
    spec: dict[str, Any]
    run_ids: list[int]
    table: dict[str, Any]
    attempt: int
    worker_id: str


class FitQueue:
    """Queued fits in SQL; each call is one write transaction."""

    def __init__(self, db: Database, settings: Settings | None = None, clock: Callable[[], datetime] = utcnow):
        self.db = db
        self.settings = settings or Settings()
        self.clock = clock

    def _lease(self, lease_s: float | None) -> timedelta:
        return timedelta(seconds=lease_s or self.settings.lease_seconds)

    def enqueue(self, user: User, request: fits.FitRequest, table: fits.RunTable) -> dict[str, Any]:
        """Store a planned fit as queued; the fit as the API shows it (`fits.fit_job_dict`)."""
        def work(session: Session) -> dict[str, Any]:
            if request.sweep_id is not None and session.get(Sweep, request.sweep_id) is None:
                raise fits.UnknownSelection(f"sweep {request.sweep_id} not found")  # deleted since it was planned
            row = Fit(owner_id=user.id, sweep_id=request.sweep_id, name=request.name,
                      spec=request.model_dump(mode="json"), status=FitStatus.queued, run_ids=table.run_ids,
                      identity=fits.fit_identity(request, table), pending_table=table.to_document(), attempts=0,
                      created_at=self.clock())
            session.add(row)
            session.flush()
            return fits.fit_dict(row, user.name, fits.record_fit_sweeps(session, row.id, request, table))
        return self.db.transact(work)

    def claim(self, worker_id: str, lease_s: float | None = None) -> ClaimedFit | None:
        """Lease the oldest queued fit to `worker_id` (None: nothing is queued)."""
        def work(session: Session) -> ClaimedFit | None:
            row = session.scalar(sa.select(Fit).where(Fit.status == FitStatus.queued).order_by(Fit.id).limit(1)
                                 .with_for_update(skip_locked=True))
            if row is None:
                return None
            now = self.clock()
            row.status, row.worker_id, row.attempts = FitStatus.running, worker_id, row.attempts + 1
            row.lease_expires_at, row.started_at = now + self._lease(lease_s), now
            owner = session.scalar(sa.select(User.name).where(User.id == row.owner_id))
            return ClaimedFit(id=row.id, owner=owner, spec=row.spec, run_ids=list(row.run_ids),
                              table=row.pending_table or {}, attempt=row.attempts, worker_id=worker_id)
        return self.db.transact(work)

    def heartbeat(self, fit_id: int, worker_id: str, lease_s: float | None = None) -> bool:
        """Renew the lease. False: the fit is no longer this worker's (its lease expired)."""
        def work(session: Session) -> bool:
            renewed = session.execute(sa.update(Fit).where(*_held(fit_id, worker_id))
                                      .values(lease_expires_at=self.clock() + self._lease(lease_s)))
            return renewed.rowcount == 1
        return self.db.transact(work)

    def complete(self, fit_id: int, worker_id: str, computed: fits.ComputedFit) -> FitStatus | None:
        """Store the result: succeeded, or failed when the fitted sweep was deleted meanwhile (as a
        fit inside its request refuses then). None: the fit was no longer this worker's."""
        def work(session: Session) -> FitStatus | None:
            row = session.scalar(sa.select(Fit).where(*_held(fit_id, worker_id)).with_for_update())
            if row is None:
                return None
            asked = row.spec.get("sweep_id")
            if asked is not None and row.sweep_id is None:  # the foreign key set it NULL
                _end(row, FitStatus.failed, self.clock(), f"sweep {asked} was deleted while it was fitted")
                return row.status
            for name, value in fits.result_columns(computed).items():
                setattr(row, name, value)
            _end(row, FitStatus.succeeded, self.clock())
            return row.status
        return self.db.transact(work)

    def fail(self, fit_id: int, worker_id: str, error: str) -> bool:
        """Record that the fit failed for good, with its error. False: it was no longer this worker's."""
        def work(session: Session) -> bool:
            row = session.scalar(sa.select(Fit).where(*_held(fit_id, worker_id)).with_for_update())
            if row is None:
                return False
            _end(row, FitStatus.failed, self.clock(), error)
            return True
        return self.db.transact(work)

    def requeue_expired(self) -> list[int]:
        """Running fits whose lease ran out go back to the queue, or fail after `max_attempts`
        attempts. Returns the ids handled."""
        def work(session: Session) -> list[int]:
            now = self.clock()
            expired = session.scalars(sa.select(Fit).where(Fit.status == FitStatus.running, Fit.lease_expires_at < now)
                                      .order_by(Fit.id).with_for_update(skip_locked=True)).all()
            for row in expired:
                lost = f"lease expired: fit worker {row.worker_id!r} stopped heartbeating"
                if row.attempts < self.settings.max_attempts:
                    row.status, row.worker_id, row.lease_expires_at, row.error = FitStatus.queued, None, None, lost
                else:
                    _end(row, FitStatus.failed, now, f"{lost} (attempt {row.attempts} of {self.settings.max_attempts})")
            return [row.id for row in expired]
        return self.db.transact(work)

    def has_queued(self) -> bool:
        with self.db.read() as session:
            return bool(session.scalar(sa.select(sa.exists().where(Fit.status == FitStatus.queued))))


def _held(fit_id: int, worker_id: str) -> tuple[sa.ColumnElement[bool], ...]:
    return Fit.id == fit_id, Fit.status == FitStatus.running, Fit.worker_id == worker_id


def _end(row: Fit, status: FitStatus, now: datetime, error: str | None = None) -> None:
    row.status, row.error, row.finished_at = status, None if error is None else error[:ERROR_CHARS], now
    row.pending_table = row.worker_id = row.lease_expires_at = None
