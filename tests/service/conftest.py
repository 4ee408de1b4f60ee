"""Real databases for the service tests: a fresh PostgreSQL database per test session
(`hjepa_test_<random>` on 127.0.0.1:5432, dropped at the end) and SQLite files, both
created by the Alembic migrations. Each test starts from empty tables."""

from __future__ import annotations

import shutil
import uuid
from collections.abc import Iterator

import psycopg
import pytest
import sqlalchemy as sa

from service.db import Database, upgrade
from service.tables import Base

PG_ADMIN_DSN = "host=127.0.0.1 port=5432 user=postgres dbname=test"
PG_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/{name}"


def create_pg_database(prefix: str) -> str:
    name = f"{prefix}_{uuid.uuid4().hex[:10]}"
    try:
        with psycopg.connect(PG_ADMIN_DSN, autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
    except psycopg.OperationalError as error:
        pytest.fail(f"PostgreSQL at 127.0.0.1:5432 is required by the service tests: {error}")
    return name


def drop_pg_database(name: str) -> None:
    with psycopg.connect(PG_ADMIN_DSN, autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(scope="session")
def pg_url() -> Iterator[str]:
    name = create_pg_database("hjepa_test")
    url = PG_URL.format(name=name)
    try:
        upgrade(url)
        yield url
    finally:
        if url in _ENGINES:
            _ENGINES.pop(url).dispose()
        drop_pg_database(name)


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("sqlite") / "template.db"
    upgrade(f"sqlite:///{path}")
    return str(path)


@pytest.fixture(params=["sqlite", "postgresql"])
def empty_url(request, tmp_path) -> Iterator[str]:
    """A database without tables (migration tests): a new SQLite file, or a new PostgreSQL database dropped after."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'fresh.db'}"
        return
    name = create_pg_database("hjepa_test_empty")
    try:
        yield PG_URL.format(name=name)
    finally:
        drop_pg_database(name)


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request, tmp_path) -> str:
    if request.param == "sqlite":
        path = tmp_path / "hjepa.db"
        shutil.copy(request.getfixturevalue("sqlite_template"), path)
        return f"sqlite:///{path}"
    url = request.getfixturevalue("pg_url")
    engine = _pg_cleaner(url)
    with engine.begin() as conn:  # DELETE is much faster than TRUNCATE on tables this small
        for table in reversed(Base.metadata.sorted_tables):
            conn.execute(table.delete())
    return url


_ENGINES: dict[str, sa.Engine] = {}


def _pg_cleaner(url: str) -> sa.Engine:
    if url not in _ENGINES:
        _ENGINES[url] = sa.create_engine(url, poolclass=sa.pool.StaticPool)
    return _ENGINES[url]


@pytest.fixture
def db(db_url) -> Iterator[Database]:
    database = Database(db_url)
    yield database
    database.dispose()


# -- the API against a real database ------------------------------------------------------------
API_LIMITS = {"max_sweep_runs": 50, "owner_quota_runs": 60, "max_body_bytes": 64_000}


@pytest.fixture
def settings(db_url, tmp_path):
    from service.settings import Settings

    return Settings(database_url=db_url, data_dir=tmp_path / "data", **API_LIMITS)


@pytest.fixture
def app(settings, db):
    from service.api.main import create_app

    return create_app(settings, db=db)


@pytest.fixture
def client(app):
    from fastapi.testclient import TestClient

    with TestClient(app) as test_client:
        yield test_client


class Member:
    def __init__(self, user, token: str):
        self.user, self.token = user, token
        self.id, self.name = user.id, user.name
        self.headers = {"Authorization": f"Bearer {token}"}


@pytest.fixture
def members(app) -> dict[str, Member]:
    """An admin and two members, each with a token."""
    from tests.service.helpers import make_user

    return {name: Member(*make_user(app.state.db, name, admin=name == "admin")) for name in ("admin", "alice", "bob")}


def pytest_configure(config):
    # starlette's TestClient warns that it prefers httpx2; the pinned stack uses httpx.
    config.addinivalue_line("filterwarnings", "ignore:Using `httpx` with `starlette.testclient`")
