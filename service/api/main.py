"""The app factory. `create_app(settings)` wires the database, error handlers, body limit and
routes; background services (the Ray scheduler) start and stop with the app.

The app never creates tables: run the migrations first (`hjepa serve` does, via
`service.db.upgrade`); `/ready` answers 503 until the schema is at the head revision.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Sequence
from contextlib import asynccontextmanager
from typing import Protocol

from fastapi import Depends, FastAPI

from service.api import docs_pages, errors
from service.api.deps import refuse_nul_query
from service.api.limits import BodyLimit
from service.api.openapi_rules import document_input_rules
from service.api.read_limit import ReadLimiter
from service.api.routes import artifacts, fits, health, jobs, reports, runs, suggestions, sweeps, users
from service.db import Database
from service.settings import Settings, export_mlflow_credentials
from service.sweep_experiments import sweep_experiments


class BackgroundService(Protocol):
    """Something that runs beside the API, e.g. the scheduler that drives `service.jobs.queue.JobQueue`."""

    def start(self, db: Database, settings: Settings) -> None: ...

    def stop(self) -> None: ...

    def wake(self) -> None:
        """New jobs were queued through the API: a scheduler looks now rather than at its next poll."""


def create_app(settings: Settings | None = None, services: Sequence[BackgroundService] = (),
               db: Database | None = None) -> FastAPI:
    settings = settings or Settings()
    export_mlflow_credentials(settings)  # fits are logged to MLflow from the API's own process
    database = db or Database(settings.database_url)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        for service in services:
            service.start(database, settings)
        try:
            yield
        finally:
            for service in reversed(services):
                service.stop()
            if db is None:
                database.dispose()

    app = FastAPI(title="hjepa-lab", version="0.1.0", lifespan=lifespan,
                  dependencies=[Depends(refuse_nul_query)], docs_url=None, redoc_url=None,  # docs_pages': offline
                  description="Sweeps of H-JEPA experiments: submit, watch, cancel, retry, query results.")
    app.state.settings = settings
    app.state.db = database
    app.state.services = tuple(services)
    app.state.read_limiter = ReadLimiter(settings.owner_reads_per_minute)
    app.state.sweep_experiments = sweep_experiments(database, settings)  # made at submission on a server
    errors.install(app)
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)
    for module in (health, users, sweeps, runs, jobs, artifacts, fits, suggestions, reports):
        app.include_router(module.router)
    docs_pages.install(app)

    def openapi() -> dict:
        if app.openapi_schema is None:
            schema = sweeps.add_sweep_spec_schema(FastAPI.openapi(app))
            app.openapi_schema = document_input_rules(errors.document_errors(schema))
        return app.openapi_schema

    app.openapi = openapi
    return app
