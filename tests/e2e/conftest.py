"""Fixtures of the end-to-end tests: the whole service (API, queue, scheduler, Ray, MLflow) on
real components, each test in its own data dir.

Ray: one local Ray per test module (`local_ray`, module scope); a cluster cannot be shared between
modules easily. The real `mlflow server` and the TCP relay that cuts it off are the workers tests'
fixtures, imported (not copied)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import sqlalchemy as sa

from tests.workers.conftest import mlflow_server, relay  # noqa: F401 - fixtures, reused

E2E_CPUS = 2


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    from workers.ray_runtime import init_ray, shutdown_ray

    init_ray(num_cpus=E2E_CPUS)
    yield
    shutdown_ray()


@dataclass
class Service:
    """An embedded deployment in one data dir: settings, migrated SQLite database, a member's token."""

    settings: object
    db: object
    token: str
    user_id: int

    @property
    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    def mlflow(self):
        from workers.tracking import client_for

        return client_for(self.settings.mlflow_tracking_uri)

    def runs(self, sweep_id: int) -> list:
        from service.tables import Run

        with self.db.read() as session:
            return list(session.scalars(sa.select(Run).where(Run.sweep_id == sweep_id).order_by(Run.id)))

    def jobs(self, sweep_id: int) -> list:
        from service.tables import Job, Run, RunJob

        with self.db.read() as session:
            ids = sa.select(RunJob.job_id).join(Run, Run.id == RunJob.run_id).where(Run.sweep_id == sweep_id)
            return list(session.scalars(sa.select(Job).where(Job.id.in_(ids)).order_by(Job.id)))

    def all_jobs(self) -> list:
        from service.tables import Job

        with self.db.read() as session:
            return list(session.scalars(sa.select(Job).order_by(Job.id)))

    def metrics(self, run_id: int) -> dict[str, float]:
        from service.tables import Metric

        with self.db.read() as session:
            return {m.key: m.value for m in session.scalars(sa.select(Metric).where(Metric.run_id == run_id)
                                                            .order_by(Metric.step))}


def make_service(data_dir: Path, **overrides) -> Service:
    from service import auth
    from service.db import Database, upgrade
    from service.settings import Settings

    settings = Settings(data_dir=data_dir, **overrides)
    upgrade(settings.database_url)
    db = Database(settings.database_url)
    with db.write() as session:
        user = auth.create_user(session, "e2e", is_admin=False)
        _, token = auth.issue_token(session, user)
    return Service(settings=settings, db=db, token=token, user_id=user.id)


@pytest.fixture
def service(tmp_path) -> Iterator[Service]:
    svc = make_service(tmp_path / "data", lease_seconds=10.0, backoff_base_seconds=0.2, backoff_max_seconds=1.0)
    yield svc
    svc.db.dispose()


def pytest_configure(config):
    # starlette's TestClient warns that it prefers httpx2; the pinned stack uses httpx.
    config.addinivalue_line("filterwarnings", "ignore:Using `httpx` with `starlette.testclient`")
