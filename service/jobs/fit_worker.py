"""The fit worker: threads of the service process that run queued fits (fits as jobs).

    worker = FitWorker(db, settings)
    worker.start()              # `settings.fit_workers` threads and a lease keeper (what `hjepa serve` runs)
    worker.run_pending()        # or: run the queued fits in the caller's thread until none is left
    worker.stop()

Each thread claims the oldest queued fit (`service.jobs.fit_queue.FitQueue.claim`), fits it with
`service.fits.compute_fit` (the same fit, plot, artifact and MLflow run as a fit inside its request)
and stores the outcome through the queue: the result, or the error (a FitRequestError's message, or
the exception's type and message). The lease keeper heartbeats every fit in flight every
`lease_seconds / 3`; a worker that dies stops heartbeating and its fits return to the queue.
Like the scheduler, the loop runs no SQL of its own (a test of the import graph keeps it so).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import uuid

from service import fits
from service.sweep_experiments import sweep_experiments
from service.db import Database
from service.jobs.fit_queue import ClaimedFit, FitQueue
from service.settings import Settings, export_mlflow_credentials

log = logging.getLogger("hjepa.fit_worker")

HEARTBEATS_PER_LEASE = 3
MIN_HEARTBEAT_S = 0.5
STOP_TIMEOUT_S = 30.0


def default_worker_id() -> str:
    return f"fits-{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}"


def describe(error: BaseException) -> str:
    """A failed fit's stored error: a refused input says why in its own words; anything else with its type."""
    if isinstance(error, fits.FitRequestError):
        return str(error)
    return f"{type(error).__name__}: {error}"


class FitWorker:
    """Runs queued fits (module doc). `FitWorker(db, settings)`; or `FitWorker(settings=settings)`
    and `start(db, settings)` as a `service.api.main.BackgroundService` beside the API."""

    def __init__(self, db: Database | None = None, settings: Settings | None = None, worker_id: str | None = None):
        self.db = db
        self.settings = settings
        self.worker_id = worker_id or default_worker_id()
        self.queue: FitQueue | None = None
        self._running: set[int] = set()  # fits in flight, heartbeated by the lease keeper
        self._lock = threading.Lock()
        self._stop = threading.Event()  # the loops claim no more
        self._wake = threading.Event()
        self._leases_done = threading.Event()  # the keeper stops, once the loops finished their fits
        self._threads: list[threading.Thread] = []
        self._keeper: threading.Thread | None = None

    def _prepare(self, db: Database | None = None, settings: Settings | None = None) -> FitQueue:
        if self.queue is None:
            self.settings = settings or self.settings or Settings()
            self.db = db or self.db or Database(self.settings.database_url)
            self.queue = FitQueue(self.db, self.settings)
            export_mlflow_credentials(self.settings)  # a fit is logged to MLflow
        return self.queue

    # -- life cycle -----------------------------------------------------------------------------
    def start(self, db: Database | None = None, settings: Settings | None = None) -> None:
        self._prepare(db, settings)
        if self._threads or not self.settings.fit_workers:
            return
        self._stop.clear()
        self._leases_done.clear()
        self._threads = [threading.Thread(target=self._loop, name=f"hjepa-fit-worker-{i}", daemon=True)
                         for i in range(self.settings.fit_workers)]
        self._keeper = threading.Thread(target=self._keep_leases, name="hjepa-fit-leases", daemon=True)
        for thread in [*self._threads, self._keeper]:
            thread.start()
        log.info("fit worker %s started (%d threads)", self.worker_id, self.settings.fit_workers)

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> None:
        """Stop claiming; wait up to `timeout` for the fits in flight (a fit is not interrupted: one
        still running when the process exits returns to the queue when its lease expires)."""
        self._stop.set()
        self._wake.set()
        for thread in self._threads:
            thread.join(timeout)
        self._leases_done.set()
        if self._keeper is not None:
            self._keeper.join(timeout)
        self._threads, self._keeper = [], None

    def wake(self) -> None:
        """A fit was queued through the API: claim now, not at the next poll."""
        self._wake.set()

    # -- work -----------------------------------------------------------------------------------
    def run_next(self) -> bool:
        """Claim one queued fit and run it in this thread. False when none was queued."""
        queue = self._prepare()
        queue.requeue_expired()
        claimed = queue.claim(self.worker_id)
        if claimed is None:
            return False
        with self._lock:
            self._running.add(claimed.id)
        try:
            self._run(queue, claimed)
        finally:
            with self._lock:
                self._running.discard(claimed.id)
        return True

    def run_pending(self) -> int:
        """Run queued fits here until none is left; how many ran."""
        done = 0
        while self.run_next():
            done += 1
        return done

    def _run(self, queue: FitQueue, claimed: ClaimedFit) -> None:
        log.info("fit %d: attempt %d for %s", claimed.id, claimed.attempt, claimed.owner)
        try:
            request = fits.FitRequest.model_validate(claimed.spec)
            table = fits.RunTable.from_document(claimed.table, claimed.run_ids)
            computed = fits.compute_fit(self.settings, claimed.owner, request, table,
                                        sweep_experiments(self.db, self.settings))
        except Exception as error:  # noqa: BLE001 - whatever the fit raised is its error, stored for its owner
            log.warning("fit %d failed: %s", claimed.id, describe(error), exc_info=not isinstance(error, ValueError))
            queue.fail(claimed.id, self.worker_id, describe(error))
            return
        status = queue.complete(claimed.id, self.worker_id, computed)
        log.info("fit %d: %s", claimed.id, status or "no longer ours (its lease expired); not stored")

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                if self.run_next():
                    continue
            except Exception:  # noqa: BLE001 - a database hiccup must not end the worker
                log.exception("fit worker %s: claiming failed; trying again", self.worker_id)
            self._wake.wait(self.settings.fit_poll_seconds)
            self._wake.clear()

    def _keep_leases(self) -> None:
        every = max(MIN_HEARTBEAT_S, self.settings.lease_seconds / HEARTBEATS_PER_LEASE)
        while not self._leases_done.wait(every):
            with self._lock:
                running = sorted(self._running)
            for fit_id in running:
                try:
                    if not self.queue.heartbeat(fit_id, self.worker_id):
                        log.warning("fit %d is no longer ours (its lease expired)", fit_id)
                except Exception:  # noqa: BLE001 - the next beat tries again
                    log.exception("fit %d: heartbeat failed", fit_id)
