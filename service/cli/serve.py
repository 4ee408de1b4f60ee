"""`hjepa serve`: migrate the database, then run the API (and its background services).

The embedded default needs nothing else: a SQLite file under ./.hjepa. For a team, set
HJEPA_DATABASE_URL (PostgreSQL) and HJEPA_RAY_ADDRESS before starting.
"""

from __future__ import annotations

import argparse

from service.settings import Settings

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000


def background_services(settings: Settings) -> list:
    """What runs beside the API (each a `service.api.main.BackgroundService`): the Ray scheduler
    (`service.jobs.scheduler.Scheduler`), unless HJEPA_SCHEDULER_ENABLED=false (an API-only
    replica; schedulers then run as `hjepa scheduler`), and the fit worker that runs queued fits
    (`service.jobs.fit_worker.FitWorker`), unless HJEPA_FIT_WORKERS=0."""
    from service.jobs.fit_worker import FitWorker
    from service.jobs.scheduler import Scheduler
    from service.settings import SchedulerConfig

    config = SchedulerConfig()
    services: list = [Scheduler(settings=settings, config=config)] if config.enabled else []
    return services + ([FitWorker(settings=settings)] if settings.fit_workers else [])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default=DEFAULT_HOST, help=f"bind address (default {DEFAULT_HOST})")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port (default {DEFAULT_PORT})")
    parser.add_argument("--no-migrate", action="store_true", help="do not run `alembic upgrade head` first")
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from service.api.main import create_app
    from service.db import upgrade

    settings = Settings()
    if not args.no_migrate:
        upgrade(settings.database_url)
    app = create_app(settings, services=background_services(settings))
    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level)
    return 0
