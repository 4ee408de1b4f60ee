"""A PostgreSQL stop and start under a live API: while the database is down every
data endpoint answers 503 with Retry-After (never 500), and once it is back the same server process
answers again, without a restart, having lost nothing and half-written nothing.

The database is this test's own PostgreSQL server (initdb and pg_ctl under a temporary folder, on a
free port), since stopping the machine's shared one would take every other test down with it. The
API runs behind a real uvicorn, its clients submit sweeps with Idempotency-Keys throughout, and
every submission that got no answer is retried with its key afterwards, as a client would."""

from __future__ import annotations

import glob
import http.client
import json
import os
import pwd
import shutil
import subprocess
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
import sqlalchemy as sa

from service.api.errors import RETRY_AFTER_S
from service.db import Database, upgrade
from service.tables import Job, Run, RunJob, Sweep
from tests.service.helpers import make_user, served, sweep_yaml
from tests.workers.conftest import free_port

pytestmark = pytest.mark.timeout(300)

OUTAGE_S = 4.0  # how long the database stays down
RUNS_PER_SWEEP = 4  # sweep_yaml(): 2 fractions x 2 seeds
BIN_DIRS = sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True)  # Debian's layout, newest first


def _server_binaries() -> Path | None:
    for folder in [*BIN_DIRS, *(os.path.dirname(p) for p in filter(None, [shutil.which("pg_ctl")]))]:
        if all(os.access(Path(folder, tool), os.X_OK) for tool in ("initdb", "pg_ctl", "postgres")):
            return Path(folder)
    return None


class OwnPostgres:
    """A PostgreSQL server of this test's own: `start()`, `stop()` (fast: sessions are cut, as in a
    crash or a restart), trust authentication on 127.0.0.1:`port`. As root, its commands run as the
    `postgres` user (initdb refuses root)."""

    def __init__(self, binaries: Path, root: Path, port: int):
        self.bin, self.root, self.port = binaries, root, port
        self.data, self.log = root / "data", root / "server.log"
        self.as_user: list[str] = []
        if os.geteuid() == 0:
            owner = pwd.getpwnam("postgres")
            os.chown(root, owner.pw_uid, owner.pw_gid)
            self.as_user = ["runuser", "-u", "postgres", "--"]

    def _run(self, tool: str, *args: str) -> None:
        subprocess.run([*self.as_user, str(self.bin / tool), *args], check=True, capture_output=True, timeout=120)

    def init(self) -> None:
        self._run("initdb", "-D", str(self.data), "-A", "trust", "-U", "postgres", "--no-sync", "-E", "UTF8")

    def start(self) -> None:
        options = f"-p {self.port} -k {self.root} -c listen_addresses=127.0.0.1 -c fsync=off"
        self._run("pg_ctl", "-D", str(self.data), "-o", options, "-l", str(self.log), "-w", "-t", "60", "start")

    def stop(self) -> None:
        self._run("pg_ctl", "-D", str(self.data), "-m", "fast", "-w", "-t", "60", "stop")

    def url(self, database: str) -> str:
        return f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/{database}?connect_timeout=5"


@pytest.fixture(scope="module")
def own_postgres():
    binaries = _server_binaries()
    if binaries is None:
        pytest.skip("no PostgreSQL server binaries (initdb, pg_ctl) to start a server of the test's own")
    if os.geteuid() == 0 and (shutil.which("runuser") is None or not _has_user("postgres")):
        pytest.skip("running as root without a `postgres` user for initdb")
    root = Path(tempfile.mkdtemp(prefix="hjepa-pg-"))  # not under pytest's root-only tmp: postgres must reach it
    server = OwnPostgres(binaries, root, free_port())
    try:
        server.init()
        server.start()
        yield server
    finally:
        try:
            server.stop()
        except subprocess.CalledProcessError:
            pass  # already stopped
        shutil.rmtree(root, ignore_errors=True)


def _has_user(name: str) -> bool:
    try:
        pwd.getpwnam(name)
        return True
    except KeyError:
        return False


@pytest.fixture(scope="module")
def database(own_postgres):
    import psycopg

    with psycopg.connect(f"host=127.0.0.1 port={own_postgres.port} user=postgres dbname=postgres",
                         autocommit=True) as conn:
        conn.execute("CREATE DATABASE hjepa")
    url = own_postgres.url("hjepa")
    upgrade(url)
    db = Database(url)
    yield db
    db.dispose()


def _request(port: int, method: str, path: str, headers: dict | None = None, body: str | None = None):
    """(status, headers, parsed body); a refused or cut connection is (None, {}, error)."""
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    try:
        connection.request(method, path, body=body, headers=headers or {})
        response = connection.getresponse()
        raw = response.read()
        return response.status, dict(response.getheaders()), json.loads(raw) if raw else None
    except OSError as error:
        return None, {}, error
    finally:
        connection.close()


class Submitter(threading.Thread):
    """Submits sweeps one after another, each under its own Idempotency-Key, until told to stop;
    records every answer."""

    def __init__(self, port: int, member_headers: dict, name: str):
        super().__init__(daemon=True)
        self.port, self.headers, self.prefix = port, member_headers, name
        self.answers: dict[str, int | None] = {}  # key -> status of its last try
        self.statuses: Counter = Counter()
        self.stopping = threading.Event()

    def submit(self, key: str):
        headers = {**self.headers, "content-type": "application/yaml", "Idempotency-Key": key}
        status, response_headers, body = _request(self.port, "POST", "/sweeps", headers, sweep_yaml(name=key))
        self.answers[key] = status
        self.statuses[status] += 1
        if status == 503:
            assert int(response_headers["retry-after"]) == RETRY_AFTER_S
        return status, body

    def run(self) -> None:
        i = 0
        while not self.stopping.is_set():
            status, _ = self.submit(f"{self.prefix}-{i}")
            i += 1
            time.sleep(0.05 if status == 202 else 0.5)  # a client backs off while the service is down


def test_a_database_restart_is_503_then_recovery_with_nothing_lost(own_postgres, database):
    from service.api.main import create_app
    from service.settings import Settings

    settings = Settings(database_url=database.url, data_dir=Path(own_postgres.root, "api"), _env_file=None)
    app = create_app(settings, db=database)
    alice = {"Authorization": f"Bearer {make_user(database, 'alice')[1]}"}
    bob = {"Authorization": f"Bearer {make_user(database, 'bob')[1]}"}
    with served(app) as port:
        submitters = [Submitter(port, alice, "alice"), Submitter(port, bob, "bob")]
        for submitter in submitters:
            submitter.start()
        time.sleep(1.5)  # sweeps go in while the database is up

        own_postgres.stop()  # cuts the pool's connections and any transaction in flight
        down_reads: Counter = Counter()
        down_until = time.monotonic() + OUTAGE_S
        while time.monotonic() < down_until:
            for path in ("/runs", "/sweeps", "/users/me", "/jobs"):
                status, headers, _ = _request(port, "GET", path, alice)
                down_reads[status] += 1
                assert status == 503, (path, status)
                assert int(headers["retry-after"]) == RETRY_AFTER_S
            assert _request(port, "GET", "/health")[0] == 200  # the process itself is alive
            assert _request(port, "GET", "/ready")[0] == 503
            time.sleep(0.2)

        own_postgres.start()  # the same API process, never restarted
        deadline = time.monotonic() + 30
        while _request(port, "GET", "/runs", alice)[0] != 200:
            assert time.monotonic() < deadline, "the API did not recover within 30 s of the database"
            time.sleep(0.2)
        recovered_s = 30 - (deadline - time.monotonic())
        time.sleep(1.0)  # and sweeps go in again
        for submitter in submitters:
            submitter.stopping.set()
            submitter.join(60)

        # Every submission that got no answer (503, or a cut connection) is retried with its key.
        for submitter in submitters:
            for key, status in list(submitter.answers.items()):
                if status != 202:
                    retried, body = submitter.submit(key)
                    assert retried == 202, (key, retried, body)
        assert _request(port, "GET", "/ready")[0] == 200

    statuses = sum((s.statuses for s in submitters), Counter())
    assert statuses[500] == 0 and not set(statuses) - {202, 503, None}, statuses
    assert statuses[503] > 0 and down_reads[503] > 0, "the outage was not seen"
    keys = [key for submitter in submitters for key in submitter.answers]
    with database.read() as session:
        sweeps = session.execute(sa.select(Sweep.id, Sweep.name)).all()
        runs = Counter(session.scalars(sa.select(Run.sweep_id)).all())
        unlinked = session.scalar(sa.select(sa.func.count()).select_from(Run)
                                  .where(~sa.exists().where(RunJob.run_id == Run.id)))
        jobs = session.scalar(sa.select(sa.func.count()).select_from(Job))
    assert sorted(name for _, name in sweeps) == sorted(keys)  # each key one sweep: none lost, none twice
    assert all(runs[sweep_id] == RUNS_PER_SWEEP for sweep_id, _ in sweeps), runs  # none half-written
    assert unlinked == 0 and jobs > 0
    print(f"\nPostgreSQL stopped {OUTAGE_S:.0f} s: {sum(down_reads.values())} reads answered 503, "
          f"submissions {dict(statuses)}, recovered {recovered_s:.1f} s after the start, "
          f"{len(sweeps)} sweeps whole, 0 lost, 0 duplicated")
