"""Engine and sessions. PostgreSQL for a team; SQLite (WAL, busy timeout) embedded.

SQLite allows one writer at a time. Every write transaction therefore starts with
`BEGIN IMMEDIATE`, taking the write lock up front (waiting up to the busy timeout) so a
read-then-update can never fail half way with "database is locked". Reads start a plain
deferred `BEGIN` and run beside the writer thanks to WAL. On PostgreSQL both are ordinary
transactions and the queue relies on `FOR UPDATE SKIP LOCKED` instead.

Tables are created only by the Alembic migrations (`upgrade(url)`), never by `create_all`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TypeVar

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.exc import OperationalError, SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

SQLITE_BUSY_TIMEOUT_MS = 30_000
WRITE_OPTION = "hjepa_write"  # execution option that marks a connection as a writer
POOL_SIZE = 10
TRANSIENT_PGCODES = {"40P01", "40001"}  # deadlock detected, serialization failure: safe to retry
TRANSIENT_RETRIES = 3

T = TypeVar("T")
# What a caller outside the SQL layer catches when the database fails or cannot be reached.
DatabaseError = SQLAlchemyError


def is_sqlite(url: str) -> bool:
    return make_url(url).get_backend_name() == "sqlite"


def display_url(url: str) -> str:
    """The URL with its password masked, for messages: stderr ends up in shell history and CI logs."""
    return make_url(url).render_as_string(hide_password=True)


def sqlite_file(url: str) -> Path | None:
    """A SQLite URL's database file, absolute; None for another database or an in-memory one."""
    if not is_sqlite(url):
        return None
    database = make_url(url).database
    return Path(database).resolve() if database and database != ":memory:" else None


def describe_database(settings) -> str:
    """Which database the settings name, said for messages: the absolute file of a SQLite database and
    how its data dir was found, or a server's URL (password masked)."""
    from service.settings import data_dir_source

    path = sqlite_file(settings.database_url)
    if path is None:
        return display_url(settings.database_url)
    found = ("HJEPA_DATABASE_URL" if path.parent != settings.data_dir.resolve()
             else f"data dir {settings.data_dir.resolve()}, from {data_dir_source(settings)}")
    return f"{path} ({found})"


def make_engine(url: str, **kwargs) -> Engine:
    if not is_sqlite(url):
        return sa.create_engine(url, pool_pre_ping=True, pool_size=POOL_SIZE, max_overflow=2 * POOL_SIZE, **kwargs)
    database = make_url(url).database
    if database and database != ":memory:":
        Path(database).parent.mkdir(parents=True, exist_ok=True)
    engine = sa.create_engine(url, connect_args={"timeout": SQLITE_BUSY_TIMEOUT_MS / 1000}, **kwargs)

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection, _record):
        dbapi_connection.isolation_level = None  # we emit BEGIN ourselves (below)
        cursor = dbapi_connection.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection):
        writer = connection.get_execution_options().get(WRITE_OPTION, False)
        connection.exec_driver_sql("BEGIN IMMEDIATE" if writer else "BEGIN")

    return engine


class Database:
    """One engine, two session factories: `read()` and `write()` (see the module docstring)."""

    def __init__(self, url: str, **engine_kwargs):
        self.url = url
        self.engine = make_engine(url, **engine_kwargs)
        self.is_sqlite = is_sqlite(url)
        self._read = sessionmaker(self.engine, expire_on_commit=False)
        self._write = sessionmaker(self.engine.execution_options(**{WRITE_OPTION: True}), expire_on_commit=False)

    def session(self, write: bool = False) -> Session:
        return (self._write if write else self._read)()

    @contextmanager
    def write(self) -> Iterator[Session]:
        """A write transaction: committed on success, rolled back on any error."""
        with self._write.begin() as session:
            yield session

    @contextmanager
    def read(self) -> Iterator[Session]:
        with self._read() as session:
            yield session

    def transact(self, work: Callable[[Session], T]) -> T:
        """Run `work` in a write transaction, retried if PostgreSQL aborted it as a deadlock victim
        (rare: the job system takes locks jobs first, then runs, each in id order)."""
        for attempt in range(TRANSIENT_RETRIES):
            try:
                with self.write() as session:
                    return work(session)
            except OperationalError as error:
                if not _is_transient(error) or attempt == TRANSIENT_RETRIES - 1:
                    raise
                time.sleep(0.01 * 2**attempt)
        raise AssertionError("unreachable")

    def dispose(self) -> None:
        self.engine.dispose()


def _is_transient(error: OperationalError) -> bool:
    return getattr(error.orig, "sqlstate", None) in TRANSIENT_PGCODES


# Indexes Alembic's autogenerate cannot compare on SQLite: SQLite does not report an index's
# column order (DESC) back, and the GIN index exists on PostgreSQL only.
SQLITE_UNCOMPARED_INDEXES = frozenset({"ix_jobs_claim", "ix_experiment_specs_spec"})


def autogenerate_filter(dialect: str):
    """`include_object` for Alembic's autogenerate / compare_metadata on `dialect`."""
    def include(obj, name, type_, reflected, compare_to) -> bool:
        return not (dialect == "sqlite" and type_ == "index" and name in SQLITE_UNCOMPARED_INDEXES)
    return include


def migrations_dir() -> Path:
    """The folder of the `migrations` package (a plain or a namespace package alike)."""
    import migrations

    for entry in migrations.__path__:
        if (Path(entry) / "env.py").is_file():
            return Path(entry)
    raise RuntimeError("the migrations package (migrations/env.py) is not installed")


def alembic_config(url: str):
    """An Alembic config for `url` that needs no alembic.ini (works from an installed package)."""
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(migrations_dir()))
    config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return config


def upgrade(url: str, revision: str = "head") -> None:
    """`alembic upgrade head` on `url`: the only way tables are created."""
    from alembic import command

    command.upgrade(alembic_config(url), revision)


def downgrade(url: str, revision: str = "base") -> None:
    from alembic import command

    command.downgrade(alembic_config(url), revision)


def current_revision(engine: Engine) -> str | None:
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as connection:
        return MigrationContext.configure(connection).get_current_revision()


def head_revision(url: str) -> str | None:
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(alembic_config(url)).get_current_head()
