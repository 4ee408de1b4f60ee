"""Compute accounting in the service on PostgreSQL and SQLite: migration 0003, the
queue storing a stage's measured seconds in its job's columns, the runs' reads and `hjepa runs
--columns` showing them, the suggestion's cost reading them, and compute C as a fit factor."""

from __future__ import annotations

import csv
import io
import json
from datetime import timedelta

import numpy as np
import pytest
import sqlalchemy as sa

from hjepa_core.configs.stages import StageSpec
from service import suggestions
from service.db import downgrade, make_engine, upgrade
from service.jobs.queue import JobQueue, job_compute
from service.jobs.run_records import record_metrics
from service.jobs.states import JobStatus, RunStatus
from service.tables import Job, Run, utcnow
from tests.service.helpers import chain, make_user, plan, submit
from tests.service.test_cli import as_alice, cli  # noqa: F401 - as_alice is a fixture
from tests.service.test_fits import (  # noqa: F401 - fixtures
    EPISODES,
    FIT_BODY,
    law_sweep,
    mlflow_uri,
    settings,
)

POSTGRES = pytest.mark.parametrize("db_url", ["postgresql"], indirect=True)
TRAINING_STEPS = 3_000  # C = 6 P D steps: a compute that grows with the model and the data, as FLOPs do
C_TRUTH = {"epsilon": 0.05, "a_C": 40.0, "alpha_C": 0.2}


# -- migration 0003 -------------------------------------------------------------------------------


def job_columns(engine) -> set[str]:
    return {c["name"] for c in sa.inspect(engine).get_columns("jobs")}


def test_0003_adds_the_jobs_compute_columns_and_a_downgrade_keeps_the_jobs(empty_url):
    upgrade(empty_url, "0002")
    engine = make_engine(empty_url)
    stamp = "'2026-01-01'"
    try:
        with engine.begin() as connection:
            connection.execute(sa.text(f"INSERT INTO users (name, is_admin, created_at) VALUES ('a', false, {stamp})"))
            connection.execute(sa.text(
                "INSERT INTO jobs (key, stage, payload, status, priority, owner_id, num_cpus, num_gpus, memory_mb, "
                f"attempts, max_attempts, created_at, updated_at) VALUES ('old', 'train', '{{}}', 'succeeded', 0, 1, "
                f"2, 0, 0, 1, 3, {stamp}, {stamp})"))
        assert not {"wall_s", "cpu_s", "gpu_s"} & job_columns(engine)
        upgrade(empty_url)
        engine.dispose()  # PostgreSQL caches the old row type per connection
        with engine.begin() as connection:  # a job finished before 0003 was not measured: NULL, not 0
            assert connection.execute(sa.text("SELECT wall_s, cpu_s, gpu_s FROM jobs")).all() == [(None, None, None)]
            connection.execute(sa.text("UPDATE jobs SET wall_s = 1.5, cpu_s = 2.75, gpu_s = 0"))
            assert connection.execute(sa.text("SELECT wall_s, cpu_s, gpu_s FROM jobs")).all() == [(1.5, 2.75, 0.0)]
        downgrade(empty_url, "0002")
        engine.dispose()
        assert not {"wall_s", "cpu_s", "gpu_s"} & job_columns(engine)
        with engine.connect() as connection:
            assert connection.execute(sa.text("SELECT key FROM jobs")).scalars().all() == ["old"]
    finally:
        engine.dispose()


# -- the queue stores it ----------------------------------------------------------------------------


def test_a_completed_job_keeps_its_stages_compute_in_its_columns(db):
    alice, _ = make_user(db, "alice")
    submit(db, alice, plan([chain("d")]))
    queue = JobQueue(db)
    [collect] = queue.claim("w")
    assert queue.complete(collect.id, {"metrics": {"dataset_trajectories": 4.0},
                                       "compute": {"wall_s": 2.5, "cpu_s": 4.25, "gpu_s": 0.0}})
    [train] = queue.claim("w")
    assert queue.complete(train.id, {"metrics": {"loss": 0.5}})  # a stage that measured nothing
    with db.read() as session:
        stored = session.get(Job, collect.id)
        assert (stored.wall_s, stored.cpu_s, stored.gpu_s) == (2.5, 4.25, 0.0)
        assert "compute" not in stored.result  # one place: the columns
        untimed = session.get(Job, train.id)
        assert (untimed.wall_s, untimed.cpu_s, untimed.gpu_s) == (None, None, None)


def test_only_finite_non_negative_numbers_are_stored_as_compute():
    assert job_compute({"wall_s": 1, "cpu_s": float("nan"), "gpu_s": -1.0}) == {"wall_s": 1.0, "cpu_s": None,
                                                                                "gpu_s": None}
    assert job_compute({"wall_s": True, "cpu_s": "3"}) == job_compute(None) == {"wall_s": None, "cpu_s": None,
                                                                                "gpu_s": None}


# -- the reads show it ------------------------------------------------------------------------------


COLLECTED = {"wall_s": 10.0, "cpu_s": 18.0, "gpu_s": 0.0}
TRAINED = {"wall_s": 100.0, "cpu_s": 190.0, "gpu_s": 100.0}
EVALUATED = {"wall_s": 20.0, "cpu_s": 21.0, "gpu_s": 0.0}


def run_through_the_queue(db, owner) -> tuple[int, list[int], dict[str, int]]:
    """Two runs sharing one collection and one training (two planners), completed with compute."""
    collect, train, evaluate = chain("d")
    other = StageSpec.build("evaluate", {"episodes": 4, "seed": 0, "planner": "flat"}, [train.key])
    stored = submit(db, owner, plan([[collect, train, evaluate], [collect, train, other]]))
    queue = JobQueue(db)
    jobs = {}
    for stage, compute, metrics in (("collect", COLLECTED, {}), ("train", TRAINED, {"flops_total": 6e12}),
                                    ("evaluate", EVALUATED, {"success_rate": 0.5})):
        for job in queue.claim("w", n=10):
            assert job.stage == stage
            jobs[stage] = job.id
            queue.complete(job.id, {"metrics": metrics, "compute": compute})
    return stored.sweep_id, stored.run_ids, jobs


def expected_compute() -> dict[str, float]:
    return {f"{stage}_{field}": value for stage, figures in (("collect", COLLECTED), ("train", TRAINED),
                                                              ("evaluate", EVALUATED)) for field, value in figures.items()}


def test_runs_and_jobs_show_the_measured_compute(client, members, db):
    alice = members["alice"]
    sweep_id, run_ids, jobs = run_through_the_queue(db, alice.user)
    detail = client.get(f"/runs/{run_ids[0]}", headers=alice.headers).json()
    assert detail["compute"] == expected_compute()
    assert detail["metrics"]["flops_total"] == 6e12  # the FLOPs are the training's metrics
    train_job = next(j for j in detail["jobs"] if j["stage"] == "train")
    assert (train_job["wall_s"], train_job["cpu_s"], train_job["gpu_s"]) == (100.0, 190.0, 100.0)
    page = client.get("/runs", params={"sweep_id": sweep_id}, headers=alice.headers).json()
    assert [r["compute"] for r in page["items"]] == [expected_compute()] * 2  # shared jobs: whole in each run
    job = client.get(f"/jobs/{jobs['collect']}", headers=alice.headers).json()
    assert (job["wall_s"], job["cpu_s"], job["gpu_s"]) == (10.0, 18.0, 0.0) and "compute" not in job["result"]


def test_hjepa_runs_columns_pick_compute_by_its_bare_or_mlflow_name(db, members, as_alice, capsys):  # noqa: F811
    sweep_id, run_ids, _ = run_through_the_queue(db, members["alice"].user)
    columns = "id,train_cpu_s,compute/collect_wall_s,evaluate_gpu_s,flops_total,compute/flops_total"
    assert cli(["runs", "--sweep", str(sweep_id), "--csv", "--columns", columns], as_alice) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert [int(r["id"]) for r in rows] == run_ids
    assert rows[0]["train_cpu_s"] == "190.0" and rows[0]["compute/collect_wall_s"] == "10.0"
    assert rows[0]["evaluate_gpu_s"] == "0.0" and rows[0]["flops_total"] == rows[0]["compute/flops_total"] == "6000000000000.0"


# -- the suggestion's cost reads it -------------------------------------------------------------------


def test_the_suggestions_cost_is_the_measured_cpu_seconds_where_stored(db):
    alice, _ = make_user(db, "alice")
    stored = submit(db, alice, plan([chain("d", seed=0), chain("d", seed=1)]))
    start = utcnow() - timedelta(hours=1)
    with db.write() as session:  # both runs: train 100 s on 2 reserved CPUs, evaluate 10 s on 1
        for job in session.scalars(sa.select(Job)):
            job.status, job.started_at = JobStatus.succeeded, start
            job.finished_at = start + timedelta(seconds=100 if job.stage == "train" else 10)
            if job.stage == "train" and job.payload["seed"] == 0:
                job.cpu_s = 150.0  # measured: the first run's training used 150 of its 200 reserved CPU-seconds
    with db.read() as session:
        cost = suggestions.run_cpu_seconds(session, stored.run_ids)
    assert cost == {stored.run_ids[0]: 150.0 + 10.0, stored.run_ids[1]: 200.0 + 10.0}


# -- compute C as a fit factor --------------------------------------------------------------------------


def store_compute_sweep(db, owner, law_sweep, seed: int = 0, without_flops: int | None = None) -> tuple[int, list[int]]:  # noqa: F811
    """The law sweep's runs succeeded, each with C = 6 P D steps FLOPs and success ~ 1 - (eps + a C^-alpha)."""
    plan_, factors = law_sweep
    stored = submit(db, owner, plan_)
    rng = np.random.default_rng(seed)
    t = C_TRUTH
    with db.write() as session:
        for index, (run_id, (P, D, _)) in enumerate(zip(stored.run_ids, factors, strict=True)):
            flops = 6.0 * P * D * TRAINING_STEPS
            success = rng.binomial(EPISODES, 1.0 - (t["epsilon"] + t["a_C"] * flops ** -t["alpha_C"])) / EPISODES
            session.execute(sa.update(Run).where(Run.id == run_id).values(status=RunStatus.succeeded))
            record_metrics(session, [run_id], {"success_rate": success, "episodes": EPISODES}, step=EPISODES)
            if index != without_flops:
                record_metrics(session, [run_id], {"flops_per_step": flops / TRAINING_STEPS, "flops_total": flops},
                               step=TRAINING_STEPS)
    return stored.sweep_id, stored.run_ids


@POSTGRES
def test_success_is_fitted_against_compute_c(client, members, db, law_sweep):  # noqa: F811
    alice = members["alice"]
    sweep_id, run_ids = store_compute_sweep(db, alice.user, law_sweep)
    response = client.post("/fits", json={**FIT_BODY, "sweep_id": sweep_id, "factors": ["C"]}, headers=alice.headers)
    assert response.status_code == 201, response.text
    stored = response.json()
    assert stored["table"]["C"] == [6.0 * P * D * TRAINING_STEPS for P, D, _ in law_sweep[1]]
    alpha = stored["fit"]["params"]["alpha_C"]
    assert alpha["lo"] <= C_TRUTH["alpha_C"] <= alpha["hi"] and alpha["identified"]
    assert stored["fit"]["n_points"] == len(run_ids) == 72


@POSTGRES
def test_c_is_refused_naming_a_run_trained_before_flops_were_counted(client, members, db, law_sweep):  # noqa: F811
    alice = members["alice"]
    sweep_id, run_ids = store_compute_sweep(db, alice.user, law_sweep, without_flops=0)
    response = client.post("/fits", json={**FIT_BODY, "sweep_id": sweep_id, "factors": ["P", "C"]},
                           headers=alice.headers)
    assert response.status_code == 422
    [error] = response.json()["detail"]
    assert error["loc"] == ["body", "factors", 1] and f"run {run_ids[0]}" in error["msg"] and "flops_total" in error["msg"]


@POSTGRES
def test_hjepa_fit_sweep_factors_c(client, members, db, law_sweep, capsys):  # noqa: F811
    from service.cli import build_parser
    from service.client import Client

    sweep_id, _ = store_compute_sweep(db, members["alice"].user, law_sweep)
    as_alice = Client("http://test", members["alice"].token, http=client)
    args = build_parser("fit").parse_args(["fit", str(sweep_id), "--factors", "C", "--bootstrap", "50", "--json"])
    assert args._run(args, client=as_alice) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(out["params"]) == {"epsilon", "a_C", "alpha_C"} and out["n_points"] == 72
