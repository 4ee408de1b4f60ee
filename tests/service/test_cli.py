"""The `hjepa` service commands against the real app (the CLI's HTTP client over TestClient)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from service.api.main import create_app
from service.cli import build_parser
from service.client import Client
from service.settings import Settings
from tests.service.helpers import sweep_yaml


def cli(command: list[str], client: Client | None = None, **kwargs) -> int:
    args = build_parser(command[0]).parse_args(command)
    return args._run(args, client=client, **kwargs) if client or kwargs else args._run(args)


@pytest.fixture
def as_alice(client, members) -> Client:
    return Client("http://test", members["alice"].token, http=client)


def test_submit_status_runs_cancel_retry(as_alice, tmp_path, capsys):
    spec = tmp_path / "sweep.yaml"
    spec.write_text(sweep_yaml("cli", grid="{model.preset: [nano, micro]}", seeds="[0, 1]"))
    assert cli(["submit", str(spec), "--json"], as_alice) == 0
    created = json.loads(capsys.readouterr().out)
    assert created["runs"] == 4

    assert cli(["status", str(created["sweep_id"])], as_alice) == 0
    out = capsys.readouterr().out
    assert "'cli' by alice" in out and "0/4" in out and "collect" in out and "(1 queued)" in out
    jobs = as_alice.sweep(created["sweep_id"])["job_ids"]
    collect = next(line for line in out.splitlines() if line.startswith("collect"))
    train = next(line for line in out.splitlines() if line.startswith("train"))
    assert collect.endswith(f"  jobs {jobs['collect']['queued'][0]}")  # the ids `hjepa logs JOB` takes
    first, *_, last = sorted(jobs["train"]["blocked"])
    assert train.endswith(f"  jobs {first}-{last}") and last - first == 3
    assert out.rstrip().endswith("what a job printed: hjepa logs JOB")

    assert cli(["runs", "--sweep", str(created["sweep_id"]), "--spec", "model.preset=nano"], as_alice) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].split() == ["id", "sweep_id", "model.preset", "seed", "status", "success_rate"]  # the default
    assert [line.split()[2:5] for line in lines[1:3]] == [["nano", "0", "queued"], ["nano", "1", "queued"]]
    assert lines[-1] == "2 of 2 runs"

    assert cli(["cancel", "run", str(created["run_ids"][0])], as_alice) == 0
    assert "cancelled 1 runs" in capsys.readouterr().out
    assert cli(["retry", "sweep", str(created["sweep_id"])], as_alice) == 0
    assert "re-queued 0 jobs" in capsys.readouterr().out  # nothing failed


@pytest.mark.parametrize("command", [["cancel", "job"], ["retry", "run"]])
def test_cancel_and_retry_say_the_apis_refusal_and_fail(as_alice, capsys, command):
    assert cli([*command, "999999"], as_alice) == 1
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.startswith(f"hjepa {command[0]}: ")
    assert f"{command[1]} 999999 not found" in captured.err


def test_status_names_each_stages_job_ids_and_the_failed_ones():
    from service.cli.status import id_ranges, job_ids_text

    assert id_ranges([5, 2, 3, 4, 9, 11, 12]) == "2-5, 9, 11-12"
    assert job_ids_text({"succeeded": [2, 3], "failed": [4], "upstream_failed": [6]}) == "  jobs 2-4, 6; failed 4, 6"


def test_cancelling_a_finished_sweep_says_so_and_changes_nothing(as_alice, db, tmp_path, capsys):
    """Every run ended (one succeeded, one failed): the sweep is not marked cancelled, the failed run
    stays failed (retry can still re-run it), and the command says the sweep had finished."""
    import sqlalchemy as sa

    from service.tables import Run
    from service.jobs.states import RunStatus

    spec = tmp_path / "sweep.yaml"
    spec.write_text(sweep_yaml("ended", grid="{model.preset: [nano, micro]}", seeds="[0]"))
    assert cli(["submit", str(spec), "--json"], as_alice) == 0
    created = json.loads(capsys.readouterr().out)
    with db.write() as session:
        for run_id, status in zip(created["run_ids"], (RunStatus.succeeded, RunStatus.failed), strict=True):
            session.execute(sa.update(Run).where(Run.id == run_id).values(status=status))
    before = as_alice.sweep(created["sweep_id"])

    assert cli(["cancel", "sweep", str(created["sweep_id"])], as_alice) == 0
    assert capsys.readouterr().out == (f"sweep {created['sweep_id']} has finished (every run of it has ended): "
                                       "nothing to cancel, nothing changed\n")
    after = as_alice.sweep(created["sweep_id"])
    assert after["cancelled_at"] is None and after["runs"] == before["runs"] == {"succeeded": 1, "failed": 1}
    assert cli(["cancel", "run", str(created["run_ids"][1]), "--json"], as_alice) == 0
    assert json.loads(capsys.readouterr().out) == {"finished": True, "jobs": 0, "runs": 0}
    assert cli(["status", str(created["sweep_id"])], as_alice) == 0
    assert "(cancelled)" not in capsys.readouterr().out


def test_errors_are_reported_not_raised(as_alice, tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nbase: {task: fly}\n")
    assert cli(["submit", str(bad)], as_alice) == 1
    assert "base.task" in capsys.readouterr().err
    assert cli(["status", "999"], as_alice) == 1
    assert "404" in capsys.readouterr().err
    assert cli(["submit", str(tmp_path / "missing.yaml")], as_alice) == 2


def test_token_bootstrap_creates_the_first_admin_directly_then_only_once(tmp_path, capsys):
    fresh = tmp_path / "fresh"
    settings = Settings(data_dir=fresh, database_url=f"sqlite:///{fresh / 'hjepa.db'}", _env_file=None)
    assert cli(["token", "create", "--admin", "root"], settings=settings) == 0
    token = capsys.readouterr().out.strip()
    assert token.startswith("hjp_")
    assert cli(["token", "create", "--admin", "second"], settings=settings) == 1  # an admin exists now

    with TestClient(create_app(settings)) as http:
        root = Client("http://test", token, http=http)
        assert root.me() == {**root.me(), "name": "root", "is_admin": True}
        # the admin creates a member and a token for them through the API
        assert cli(["token", "create", "carol", "--label", "laptop"], root, settings=settings) == 0
        carol = Client("http://test", capsys.readouterr().out.strip(), http=http)
        assert carol.me()["name"] == "carol" and not carol.me()["is_admin"]
        assert cli(["token", "list", "carol"], carol, settings=settings) == 0
        assert "laptop" in capsys.readouterr().out


def test_commands_find_the_data_dir_as_the_server_does_and_say_which_database(tmp_path, monkeypatch, capsys):
    """From a folder below a tree that holds .hjepa, the bootstrap writes to that tree's database (where
    `hjepa serve` started in the tree keeps its data) and names it; in a tree without one it makes
    ./.hjepa and says the database is new."""
    from service.settings import nearest_data_dir

    monkeypatch.delenv("HJEPA_DATA_DIR", raising=False)
    monkeypatch.delenv("HJEPA_DATABASE_URL", raising=False)
    tree = tmp_path / "tree"
    (tree / ".hjepa").mkdir(parents=True)
    below = tree / "notebooks" / "scratch"
    below.mkdir(parents=True)
    assert nearest_data_dir(below) == tree / ".hjepa" and nearest_data_dir(tmp_path) == Path(".hjepa")
    monkeypatch.chdir(below)
    assert cli(["token", "create", "--admin", "root"], settings=Settings(_env_file=None)) == 0
    err = capsys.readouterr().err
    database = tree / ".hjepa" / "hjepa.db"
    assert database.is_file() and not (below / ".hjepa").exists()
    assert f"bootstrapped admin 'root' in {database} (data dir {tree / '.hjepa'}, from the nearest .hjepa " in err
    assert "that database is new: no `hjepa serve` has used it yet" in err

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    monkeypatch.setenv("HJEPA_DATA_DIR", str(tree / ".hjepa"))
    assert cli(["token", "create", "--admin", "again"], settings=Settings(_env_file=None)) == 1
    assert f"an admin exists already in {database} (data dir {tree / '.hjepa'}, from HJEPA_DATA_DIR=" in \
        capsys.readouterr().err


def test_token_bootstrap_masks_the_database_password(pg_url, capsys, tmp_path):
    from service.tables import Base

    engine = sa.create_engine(pg_url, poolclass=sa.pool.NullPool)
    with engine.begin() as conn:  # an empty database, so the bootstrap creates the first admin
        for table in reversed(Base.metadata.sorted_tables):
            conn.execute(table.delete())
    engine.dispose()
    with_password = pg_url.replace("postgres@", "postgres:s3cret-pw@")  # trust auth ignores it
    settings = Settings(data_dir=tmp_path, database_url=with_password, _env_file=None)
    assert cli(["token", "create", "--admin", "root"], settings=settings) == 0
    captured = capsys.readouterr()
    assert captured.out.strip().startswith("hjp_")
    assert "s3cret-pw" not in captured.err + captured.out
    assert "postgres:***@127.0.0.1" in captured.err
