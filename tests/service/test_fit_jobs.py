"""Large fits as jobs, on SQLite and PostgreSQL: the size rule, 202 and a status to
poll, the same result as a fit inside its request, failures stored with their error, lost workers'
leases, and `hjepa fit` waiting for a queued fit.

The law sweep of test_fits (72 runs with success rates drawn from a known Eq. 15) is fitted with
few resamples and no leave-one-out, so each fit takes a second or two; the threshold is set in the
test's settings between a "small" and a "large" request on those 72 runs.
"""

from __future__ import annotations

import json
import math
import time

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from hjepa_core.configs.scaling import OBJECTIVES
from service import fits
from service.api.main import create_app
from service.api.routes.fits import prefers_async
from service.cli import build_parser
from service.client import Client
from service.fit_submission import OBJECTIVE_WORK, fit_work
from service.jobs.fit_queue import FitQueue
from service.jobs.fit_worker import FitWorker
from service.jobs.states import FitStatus
from service.settings import Settings
from service.tables import Fit, Sweep
from tests.service.conftest import API_LIMITS
from tests.service.helpers import Clock, row_counts
from tests.service.test_fits import law_sweep, mlflow_uri, store_law_sweep  # noqa: F401 - fixtures

RUNS = 72
SMALL = {"config": {"n_bootstrap": 10, "seed": 0, "leave_one_out": False}}  # 11 x 72 = 792 refits x runs
LARGE = {"config": {"n_bootstrap": 30, "seed": 0, "leave_one_out": False}}  # 31 x 72 = 2,232
THRESHOLD = 2_000
POLL_TIMEOUT_S = 120.0
FIT_FIELDS = ("run_ids", "fit", "selection", "table", "request", "sweep_id", "name", "owner", "status")


@pytest.fixture
def settings(db_url, tmp_path, mlflow_uri):  # noqa: F811 - the fixture imported above
    return Settings(database_url=db_url, data_dir=tmp_path / "data", mlflow_tracking_uri=mlflow_uri,
                    fit_sync_max_work=THRESHOLD, fit_poll_seconds=0.05, **API_LIMITS)


@pytest.fixture
def worker_client(settings, db):
    """An app with a fit worker beside it, as `hjepa serve` runs one."""
    with TestClient(create_app(settings, services=[FitWorker(settings=settings)], db=db)) as client:
        yield client


def post_fit(client, member, body, **extra):
    headers = {**member.headers, **extra.pop("headers", {})}
    return client.post("/fits", json={**body, **extra}, headers=headers)


def poll(client, member, fit_id: int) -> dict:
    deadline = time.monotonic() + POLL_TIMEOUT_S
    while time.monotonic() < deadline:
        response = client.get(f"/fits/{fit_id}", headers=member.headers)
        assert response.status_code == 200, response.text
        if response.json()["status"] not in ("queued", "running"):
            return response.json()
        time.sleep(0.05)
    raise AssertionError(f"fit {fit_id} still pending after {POLL_TIMEOUT_S} s")


def test_the_size_rule_counts_refits_times_runs():
    config = fits.FitRequest(sweep_id=1, **LARGE).config
    assert fit_work(config, RUNS) == 31 * RUNS > THRESHOLD > fit_work(fits.FitRequest(sweep_id=1, **SMALL).config, RUNS)
    with_loo = config.model_copy(update={"leave_one_out": True})
    assert fit_work(with_loo, RUNS) == (1 + 30 + RUNS) * RUNS  # a leave-one-out refit per run
    assert Settings().fit_sync_max_work == 500_000  # typed and documented in settings, not a constant here
    assert prefers_async("respond-async") and prefers_async("wait=10, Respond-Async ;x=1")
    assert not prefers_async(None) and not prefers_async("return=minimal") and not prefers_async("respond-asyncx")


def test_a_huber_log_refit_weighs_what_it_costs():
    config = fits.FitRequest(sweep_id=1, **LARGE).config
    huber = config.model_copy(update={"objective": "huber-log"})
    assert set(OBJECTIVE_WORK) == set(OBJECTIVES) and OBJECTIVE_WORK["wls"] == 1.0  # each one measured
    assert fit_work(huber, RUNS) == math.ceil(5.2 * 31 * RUNS) > 5 * fit_work(config, RUNS)
    # the same request is small under wls and a job under huber-log
    small = fits.FitRequest(sweep_id=1, **SMALL).config
    assert fit_work(small, RUNS) < THRESHOLD < fit_work(small.model_copy(update={"objective": "huber-log"}), RUNS)


def test_a_small_fit_stays_in_its_request(client, members, db, law_sweep):  # noqa: F811
    alice = members["alice"]
    sweep_id, run_ids = store_law_sweep(db, alice.user, law_sweep)
    response = post_fit(client, alice, SMALL, sweep_id=sweep_id)
    assert response.status_code == 201, response.text
    stored = response.json()
    assert stored["status"] == "succeeded" and stored["run_ids"] == run_ids and "Location" not in response.headers
    assert stored["fit"]["n_bootstrap"] == 10 and stored["fit"]["n_points"] == RUNS
    assert client.get(f"/fits/{stored['id']}", headers=alice.headers).json() == stored


def test_a_large_fit_is_queued_polled_and_equals_the_fit_in_a_request(client, members, db, settings,
                                                                      law_sweep):  # noqa: F811
    alice, bob = members["alice"], members["bob"]
    sweep_id, run_ids = store_law_sweep(db, alice.user, law_sweep)

    queued = post_fit(client, bob, LARGE, sweep_id=sweep_id, name="big")  # this app runs no fit worker
    assert queued.status_code == 202, queued.text
    job = queued.json()
    assert queued.headers["Location"] == job["status_url"] == f"/fits/{job['id']}"
    assert job["status"] == "queued" and job["run_ids"] == run_ids and job["owner"] == "bob" and job["error"] is None
    assert "Preference-Applied" not in queued.headers  # queued for its size, not asked for
    assert client.get(job["status_url"], headers=alice.headers).json() == job
    assert client.get(f"/fits/{job['id']}/plot.png", headers=alice.headers).status_code == 409
    assert client.get("/fits", headers=alice.headers).json()["total"] == 0  # lists show fits with a result
    assert client.get(f"/sweeps/{sweep_id}/fit", headers=alice.headers).status_code == 404
    with db.read() as session:  # nothing of a result yet: only the request, its runs and their table
        row = session.get(Fit, job["id"])
        assert row.parameters is row.intervals is row.diagnostics is row.plot_uri is None
        assert row.pending_table["columns"]["run_id"] == run_ids and row.attempts == 0

    assert FitWorker(db, settings, worker_id="w1").run_pending() == 1
    done = poll(client, alice, job["id"])
    assert done["status"] == "succeeded" and done["id"] == job["id"] and done["created_at"] == job["created_at"]
    with db.read() as session:
        row = session.get(Fit, job["id"])
        assert row.pending_table is None and row.worker_id is None and row.attempts == 1 and row.error is None
        assert row.started_at is not None and row.finished_at >= row.started_at

    # asked for again, the identical fit is the stored one (200, `reused`), not stored a second time
    again = post_fit(client, alice, LARGE, sweep_id=sweep_id, name="another label")
    assert again.status_code == 200 and again.headers["Location"] == f"/fits/{job['id']}"
    assert again.json()["reused"] is True and again.json()["id"] == job["id"] and again.json()["owner"] == "bob"
    # the same request answered inside its request (a threshold above it) gives the same fit; the stored
    # one is forgotten as identical first, so that it is fitted again
    with db.write() as session:
        session.get(Fit, job["id"]).identity = None
    inline = settings.model_copy(update={"fit_sync_max_work": 10**9})
    with TestClient(create_app(inline, db=db)) as sync_client:
        direct = post_fit(sync_client, bob, LARGE, sweep_id=sweep_id, name="big")
    assert direct.status_code == 201, direct.text
    direct = direct.json()
    assert set(direct) == set(done)
    assert {k: done[k] for k in FIT_FIELDS} == {k: direct[k] for k in FIT_FIELDS}
    assert done["mlflow"]["logged"] is True and done["mlflow"]["run_id"] == direct["mlflow"]["run_id"]
    assert done["fit"]["n_bootstrap"] == 30 and done["fit"]["convergence"]["converged"] is True

    plot = client.get(done["plot_url"], headers=alice.headers)
    assert plot.status_code == 200 and plot.content.startswith(b"\x89PNG")
    listed = client.get("/fits", params={"sweep_id": sweep_id}, headers=alice.headers).json()
    assert [f["id"] for f in listed["items"]] == [direct["id"], done["id"]]


def test_a_fit_worker_beside_the_api_runs_it_off_the_request_thread(worker_client, members, db,
                                                                    law_sweep):  # noqa: F811
    alice = members["alice"]
    sweep_id, _ = store_law_sweep(db, alice.user, law_sweep)
    response = post_fit(worker_client, alice, SMALL, sweep_id=sweep_id, headers={"Prefer": "respond-async"})
    assert response.status_code == 202, response.text  # small, but asked for as a job
    assert response.headers["Preference-Applied"] == "respond-async"
    assert response.json()["status"] == "queued"  # answered before it was fitted
    done = poll(worker_client, alice, response.json()["id"])  # nobody but the worker thread fits it
    assert done["status"] == "succeeded" and done["fit"]["n_points"] == RUNS and done["fit"]["n_bootstrap"] == 10
    with db.read() as session:
        row = session.get(Fit, done["id"])
        assert row.worker_id is None and row.attempts == 1 and row.pending_table is None


def test_bad_input_to_a_large_fit_is_a_422_at_once_and_queues_nothing(client, members, db, law_sweep):  # noqa: F811
    alice = members["alice"]
    full_id, _ = store_law_sweep(db, alice.user, law_sweep)
    few_id, _ = store_law_sweep(db, alice.user, law_sweep, succeeded=lambda i: i % 12 == 0)
    async_ = {"headers": {"Prefer": "respond-async"}}

    def refused(status: int, loc: list, needle: str, **body) -> None:
        response = post_fit(client, alice, LARGE, **body, **async_)
        assert response.status_code == status, response.text
        detail = response.json()["detail"]
        assert needle in json.dumps(detail), detail
        if loc:
            assert detail[0]["loc"] == loc, detail

    refused(422, ["body", "target"], "target metric 'succes' is missing", sweep_id=full_id, target="succes")
    refused(422, ["body", "factors", 1], "factor 'spec.data.trajectories' does not vary", sweep_id=full_id,
            factors=["P", "spec.data.trajectories"])  # checked while the runs are tabulated, before queueing
    refused(422, ["body"], "too few runs: 6 runs for 7 parameters", sweep_id=few_id)
    refused(422, ["body", "config"], "n_bootstrap: at most", sweep_id=full_id,
            config={"n_bootstrap": fits.MAX_BOOTSTRAP + 1})
    refused(404, [], "sweep 999 not found", sweep_id=999)
    assert row_counts(db)["fits"] == 0


def test_a_fit_that_fails_on_the_worker_is_failed_with_its_error(client, members, db, settings, monkeypatch,
                                                                 law_sweep):  # noqa: F811
    alice = members["alice"]
    sweep_id, _ = store_law_sweep(db, alice.user, law_sweep)
    crashing = post_fit(client, alice, LARGE, sweep_id=sweep_id).json()
    other_seed = {"config": {**LARGE["config"], "seed": 1}}  # another fit: an identical one would be this one
    deleted = post_fit(client, alice, other_seed, sweep_id=sweep_id, name="sweep goes away").json()
    assert deleted["id"] != crashing["id"]

    def explode(*args, **kwargs):
        raise FloatingPointError("solver diverged")

    monkeypatch.setattr(fits.computation, "fit_scaling_law", explode)
    worker = FitWorker(db, settings, worker_id="w1")
    assert worker.run_next() is True  # the oldest first
    failed = client.get(f"/fits/{crashing['id']}", headers=alice.headers).json()
    assert failed["status"] == "failed" and failed["error"] == "FloatingPointError: solver diverged"
    assert failed["finished_at"] is not None and "fit" not in failed
    monkeypatch.undo()

    with db.write() as session:  # the sweep is deleted while its fit waits (its runs go with it)
        session.execute(sa.delete(Sweep).where(Sweep.id == sweep_id))
    assert worker.run_pending() == 1
    gone = client.get(f"/fits/{deleted['id']}", headers=alice.headers).json()
    assert gone["status"] == "failed" and gone["error"] == f"sweep {sweep_id} was deleted while it was fitted"
    with db.read() as session:  # nothing half-written: no result, no pending table
        for fit_id in (crashing["id"], deleted["id"]):
            row = session.get(Fit, fit_id)
            assert row.parameters is row.intervals is row.diagnostics is row.pending_table is None
    assert client.get("/fits", headers=alice.headers).json()["total"] == 0
    assert client.get(f"/fits/{deleted['id']}/plot.png", headers=alice.headers).status_code == 409


def test_a_lost_workers_fit_returns_to_the_queue_then_fails_after_its_attempts(client, members, db, settings,
                                                                              law_sweep):  # noqa: F811
    alice = members["alice"]
    sweep_id, _ = store_law_sweep(db, alice.user, law_sweep)
    fit_id = post_fit(client, alice, LARGE, sweep_id=sweep_id).json()["id"]
    clock = Clock()
    queue = FitQueue(db, settings.model_copy(update={"lease_seconds": 10, "max_attempts": 2}), clock=clock)

    first = queue.claim("dead-worker")
    assert first.id == fit_id and first.attempt == 1 and first.owner == "alice"
    assert queue.claim("other") is None  # running: no one else gets it
    clock.advance(5)
    assert queue.heartbeat(fit_id, "dead-worker") and queue.requeue_expired() == []
    clock.advance(11)
    assert not queue.heartbeat(fit_id, "someone-else") and queue.requeue_expired() == [fit_id]
    again = client.get(f"/fits/{fit_id}", headers=alice.headers).json()
    assert again["status"] == "queued" and "stopped heartbeating" in again["error"] and again["attempts"] == 1

    second = queue.claim("dead-worker-2")
    assert second.attempt == 2 and second.table == first.table
    clock.advance(11)
    assert queue.requeue_expired() == [fit_id]
    lost = client.get(f"/fits/{fit_id}", headers=alice.headers).json()
    assert lost["status"] == "failed" and "(attempt 2 of 2)" in lost["error"]
    # the second worker comes back with an outcome: the fit is no longer its own, nothing is stored
    assert queue.fail(fit_id, "dead-worker-2", "late") is False
    with db.read() as session:
        assert session.get(Fit, fit_id).status == FitStatus.failed


def test_claims_skip_a_fit_another_worker_has_locked(client, members, db, law_sweep, settings):  # noqa: F811
    if db.is_sqlite:
        pytest.skip("SQLite serialises writers; SKIP LOCKED is PostgreSQL's")
    alice = members["alice"]
    sweep_id, _ = store_law_sweep(db, alice.user, law_sweep)
    first, second = (post_fit(client, alice, {"config": {**LARGE["config"], "seed": seed}}, sweep_id=sweep_id)
                     .json()["id"] for seed in range(2))  # two fits (an identical request would get the first)
    queue = FitQueue(db, settings)
    with db.engine.connect() as other, other.begin():  # another worker's claim, still in its transaction
        other.execute(sa.select(Fit.id).where(Fit.id == first).with_for_update())
        claimed = queue.claim("w2")
        assert claimed is not None and claimed.id == second  # not waiting on the locked row
    assert queue.claim("w1").id == first


def test_cli_waits_for_a_queued_fit_and_prints_what_a_fit_in_a_request_prints(worker_client, client, members, db,
                                                                              law_sweep, capsys):  # noqa: F811
    if not db.is_sqlite:
        pytest.skip("the CLI only talks HTTP; the database was covered above")
    sweep_id, run_ids = store_law_sweep(db, members["alice"].user, law_sweep)
    token = members["alice"].token

    def cli(http, *argv: str) -> int:
        args = build_parser("fit").parse_args(["fit", *argv])
        return args._run(args, client=Client("http://test", token, http=http))

    large = (str(sweep_id), "--bootstrap", "30", "--no-loo")
    assert cli(worker_client, *large, "--json") == 0
    captured = capsys.readouterr()
    assert "queued (a large fit runs as a job); waiting" in captured.err
    queued = json.loads(captured.out.strip().splitlines()[-1])
    assert queued["run_ids"] == run_ids and queued["n_points"] == RUNS and queued["n_bootstrap"] == 30

    assert cli(worker_client, *large) == 0
    text = capsys.readouterr().out
    assert f"of sweep {sweep_id}: 72 of 72 runs" in text and "fit of 1 - success_rate" in text

    inline = client.app.state.settings.model_copy(update={"fit_sync_max_work": 10**9})
    with TestClient(create_app(inline, db=db)) as sync_client:  # the same fit inside its request
        assert cli(sync_client, *large, "--json") == 0
    direct = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {k: v for k, v in direct.items() if k != "fit_id"} == {k: v for k, v in queued.items() if k != "fit_id"}

    assert cli(client, str(sweep_id), "--bootstrap", "10", "--no-loo", "--no-wait", "--json") == 0  # no worker here
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["status"] == "queued" and out["status_url"] == f"/fits/{out['fit_id']}"
    assert cli(client, str(sweep_id), "--no-wait", "--plot", "x.png") == 2


def test_cli_reports_a_failed_fit(worker_client, members, db, law_sweep, capsys, monkeypatch):  # noqa: F811
    if not db.is_sqlite:
        pytest.skip("the CLI only talks HTTP; the database was covered above")
    sweep_id, _ = store_law_sweep(db, members["alice"].user, law_sweep)

    def explode(*args, **kwargs):
        raise MemoryError("out of memory")

    monkeypatch.setattr(fits.computation, "fit_scaling_law", explode)
    args = build_parser("fit").parse_args(["fit", str(sweep_id), "--bootstrap", "30", "--no-loo"])
    assert args._run(args, client=Client("http://test", members["alice"].token, http=worker_client)) == 1
    err = capsys.readouterr().err
    assert "failed: MemoryError: out of memory" in err


def test_hjepa_serve_runs_a_fit_worker_unless_told_not_to(monkeypatch):
    from service.cli.serve import background_services

    monkeypatch.setenv("HJEPA_SCHEDULER_ENABLED", "false")  # an API-only replica still runs queued fits
    assert [type(s).__name__ for s in background_services(Settings(fit_workers=1))] == ["FitWorker"]
    assert background_services(Settings(fit_workers=0)) == []
