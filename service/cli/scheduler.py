"""`hjepa scheduler`: a scheduler without the API. It claims jobs from the database and runs them
on Ray (`service.jobs.scheduler`); `hjepa serve` runs one beside the API unless
HJEPA_SCHEDULER_ENABLED=false.

Several may run at once against one database (the queue's leases keep every job with one of
them). Give a scheduler a stable `--worker-id` and a restart re-adopts the jobs it held;
otherwise they return to the queue when their leases expire. Settings: HJEPA_DATABASE_URL,
HJEPA_RAY_ADDRESS, HJEPA_MLFLOW_TRACKING_URI, HJEPA_ARTIFACT_ROOT, HJEPA_SCHEDULER_* (see
`service.settings.SchedulerConfig`).
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading

from service.settings import Settings

EXIT_TIMEOUT = 1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--worker-id", help="lease holder name (default: HJEPA_SCHEDULER_WORKER_ID, else unique)")
    parser.add_argument("--until-idle", type=float, metavar="SECONDS",
                        help="exit once no job is left (status 1 if SECONDS pass first) instead of running forever")
    parser.add_argument("--no-migrate", action="store_true", help="do not run `alembic upgrade head` first")
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


def run(args: argparse.Namespace) -> int:
    from service.db import Database, upgrade
    from service.jobs.scheduler import Scheduler
    from service.settings import SchedulerConfig

    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    settings = Settings()
    config = SchedulerConfig(**({"worker_id": args.worker_id} if args.worker_id else {}))
    if not args.no_migrate:
        upgrade(settings.database_url)
    db = Database(settings.database_url)
    scheduler = Scheduler(db, settings, config)
    try:
        if args.until_idle is not None:
            return 0 if scheduler.run_until_idle(args.until_idle) else EXIT_TIMEOUT
        stopping = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stopping.set())
        scheduler.start()
        print(f"scheduler {scheduler.worker_id} running; Ctrl-C to stop", flush=True)
        try:
            stopping.wait()
        except KeyboardInterrupt:
            pass
        return 0
    finally:
        scheduler.stop()
        db.dispose()
