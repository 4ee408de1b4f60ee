"""Sweeps end to end on one local Ray: POST /sweeps -> queue -> scheduler -> Ray tasks -> results in
SQL and MLflow; an MLflow outage; and kill -9 of the training worker."""

from __future__ import annotations

import os
import signal
import time

import ray
import sqlalchemy as sa
from fastapi.testclient import TestClient

from service.api.main import create_app
from service.tables import Artifact, Job
from service.jobs.scheduler import Scheduler
from service.settings import SchedulerConfig
from service.jobs.states import JobStatus, RunStatus, Stage
from tests.e2e.specs import sweep_experiment, sweep_yaml
from workers.artifacts import open_store
from workers.tasks import latest_checkpoint, ray_options, run_train
from workers.tracking import RUN_KEY_TAG, RUN_TAGS

YAML = {"content-type": "application/yaml"}
SWEEP_TIMEOUT_S = 600  # a few CPU-seconds per training (its closing probe included); Ray workers importing torch on a loaded machine take long


def submit(client: TestClient, service, text: str) -> int:
    response = client.post("/sweeps", content=text, headers={**service.headers, **YAML})
    assert response.status_code == 202, response.text
    return response.json()["sweep_id"]


def job_status(service, job_id: int) -> JobStatus:
    return next(j.status for j in service.all_jobs() if j.id == job_id)


def mlflow_runs(service, sweep_id: int) -> list:
    client = service.mlflow()
    experiment = sweep_experiment(client, sweep_id)
    return [] if experiment is None else client.search_runs([experiment.experiment_id])


def test_a_sweep_goes_through_the_api_queue_scheduler_and_ray(local_ray, service):
    scheduler = Scheduler(service.db, service.settings, SchedulerConfig(worker_id="e2e-sweep"))
    with TestClient(create_app(service.settings, services=[scheduler], db=service.db)) as client:
        sweep_id = submit(client, service, sweep_yaml("e2e", {"data.fraction": [0.5, 1.0]}, seeds=[0, 1]))
        assert scheduler.run_until_idle(SWEEP_TIMEOUT_S)
        progress = client.get(f"/sweeps/{sweep_id}", headers=service.headers).json()
    assert progress["runs"] == {"succeeded": 4}

    jobs = service.jobs(sweep_id)
    assert [j.stage for j in jobs].count(Stage.collect) == 1  # both fractions share one collection
    assert len(jobs) == 9 and all(j.status == JobStatus.succeeded and j.attempts == 1 for j in jobs)
    [collect] = [j for j in jobs if j.stage == Stage.collect]
    assert collect.result["details"]["shards"] == 2  # fanned out over both shards, then finalized
    # every stage measured what it cost (compute accounting): its job's columns, on CPU no GPU-seconds
    assert all(j.wall_s > 0 and j.cpu_s > 0 and j.gpu_s == 0.0 for j in jobs)
    assert collect.result["details"]["compute_shards"] == 2 and "compute" not in collect.result
    store = open_store(service.settings.artifact_root)
    with service.db.read() as session:
        artifacts = {a.job_id: a for a in session.scalars(sa.select(Artifact))}
    for job in jobs:  # every job published its output, recorded with its checksum
        record = artifacts[job.id]
        key = f"{record.kind}/{job.key}"
        assert record.uri == store.uri_for(key)
        assert record.checksum == "sha256:" + store.completion(key).sha256

    runs = service.runs(sweep_id)
    found = {r.data.tags[RUN_KEY_TAG]: r for r in mlflow_runs(service, sweep_id)}
    assert sorted(found) == sorted(str(run.id) for run in runs)  # one MLflow run per run row
    client = service.mlflow()
    for run in runs:
        assert run.status == RunStatus.succeeded
        metrics = service.metrics(run.id)  # kept in SQL, whatever MLflow does
        assert metrics["dataset_trajectories"] == 4.0 and "loss" in metrics
        assert metrics["flops_total"] == 4 * metrics["flops_per_step"] > 0  # 4 training steps
        assert 0.0 <= metrics["success_rate"] <= 1.0
        tracked = found[str(run.id)]
        assert tracked.info.run_id == run.mlflow_run_id and tracked.info.status == "FINISHED"
        assert set(RUN_TAGS) <= set(tracked.data.tags)
        assert tracked.data.tags["owner"] == "e2e" and tracked.data.tags["spec_hash"] == run.spec_hash
        assert tracked.data.tags["seed"] == str(run.seed) and tracked.data.tags["sweep"] == str(sweep_id)
        params = tracked.data.params
        assert params["model.preset"] == "nano" and params["seed"] == str(run.seed)
        assert params["data.fraction"] == str(run.params["data.fraction"])
        # MLflow names them by stage (SQL keeps the stage's own names): workers.metric_names
        assert tracked.data.metrics["eval/success_rate"] == metrics["success_rate"]
        assert sorted(m.step for m in client.get_metric_history(run.mlflow_run_id, "train/loss")) == [0, 1, 2, 3]
        assert "success_rate" not in tracked.data.metrics and "loss" not in tracked.data.metrics
        assert tracked.data.metrics["compute/flops_total"] == metrics["flops_total"]
        assert {f"compute/{stage}_cpu_s" for stage in ("collect", "train", "evaluate")} <= set(tracked.data.metrics)
        assert tracked.data.tags["artifact.checkpoint"].endswith("/final.pt")
        assert "checkpoint/final.pt" in {f.path for f in client.list_artifacts(run.mlflow_run_id, "checkpoint")}
        assert tracked.data.tags["mlflow.user"] == "e2e"  # the UI's "Created by"
        assert tracked.info.run_name == f"nano L2 D{run.params['data.fraction']} s{run.seed}"
    experiment = sweep_experiment(client, sweep_id)
    assert experiment.tags["mlflow.experimentKind"] == "custom_model_development"  # opens on the runs table
    assert experiment.tags["mlflow.note.content"].startswith(f"**e2e** (sweep {sweep_id}, submitted by e2e, 4 runs)")


def test_a_stage_that_refuses_its_input_fails_once_and_fails_its_run(local_ray, service):
    """A stage that refuses its input raises a ValueError, which no retry can fix, so the job fails at
    its first attempt (what ran before it is kept). Submission refuses a one-level model planned
    hierarchically, so the evaluate job is edited into one here, as a job stored before that check was."""
    scheduler = Scheduler(service.db, service.settings, SchedulerConfig(worker_id="e2e-refused"))
    text = sweep_yaml("refused", model={"preset": "nano", "levels": 1}, planner={"kind": "flat"})
    with TestClient(create_app(service.settings, services=[scheduler], db=service.db)) as client:
        hierarchical = sweep_yaml("refused", model={"preset": "nano", "levels": 1}, planner={"kind": "hierarchical"})
        refused = client.post("/sweeps", content=hierarchical, headers={**service.headers, **YAML})
        assert refused.status_code == 422 and "planner.kind='hierarchical'" in refused.text
        sweep_id = submit(client, service, text)
        [evaluate] = [j for j in service.jobs(sweep_id) if j.stage == Stage.evaluate]
        payload = {**evaluate.payload, "planner": {**evaluate.payload["planner"], "kind": "hierarchical"}}
        with service.db.write() as session:
            session.execute(sa.update(Job).where(Job.id == evaluate.id).values(payload=payload))
        assert scheduler.run_until_idle(SWEEP_TIMEOUT_S)
    by_stage = {j.stage: j for j in service.jobs(sweep_id)}
    assert by_stage[Stage.collect].status == by_stage[Stage.train].status == JobStatus.succeeded
    evaluate = by_stage[Stage.evaluate]
    assert evaluate.status == JobStatus.failed and evaluate.attempts == 1
    assert "levels >= 2" in evaluate.error and "levels >= 2" in evaluate.log_tail
    [run] = service.runs(sweep_id)
    assert run.status == RunStatus.failed and "loss" in service.metrics(run.id)
    [tracked] = mlflow_runs(service, sweep_id)
    assert tracked.info.status == "FAILED"


def test_an_mlflow_outage_fails_no_job_and_sql_keeps_every_metric(local_ray, tmp_path, relay):
    """MLflow unreachable when the sweep starts (the collection runs untracked) and again during
    training (the stage's logger buffers, then catches up): no job fails or retries."""
    from tests.e2e.conftest import make_service

    service = make_service(tmp_path / "data", mlflow_tracking_uri=relay.uri, lease_seconds=10.0)
    scheduler = Scheduler(service.db, service.settings,
                          SchedulerConfig(worker_id="e2e-outage", mlflow_retry_seconds=0))  # retry at once
    steps = 200
    text = sweep_yaml("outage", train={"steps": steps, "batch_size": 16, "log_every": 1, "checkpoint_every": 20})
    with TestClient(create_app(service.settings, services=[scheduler], db=service.db)) as client:
        sweep_id = submit(client, service, text)  # the relay is down: nothing listens on its port
        deadline = time.monotonic() + SWEEP_TIMEOUT_S
        while scheduler.tracking.last_error is None:  # the collection's MLflow run could not be made
            assert time.monotonic() < deadline, "the scheduler never tried MLflow"
            time.sleep(0.05)
        relay.up()  # back before the collection (a second at least) is done: training is tracked
        [train] = [j for j in service.jobs(sweep_id) if j.stage == Stage.train]
        staging = open_store(service.settings.artifact_root).staging(f"checkpoint/{train.key}")
        while latest_checkpoint(staging) is None and job_status(service, train.id) != JobStatus.succeeded:
            assert time.monotonic() < deadline, "training never started"
            time.sleep(0.05)
        relay.down()  # mid-training
        time.sleep(2.0)
        relay.up()
        assert scheduler.run_until_idle(SWEEP_TIMEOUT_S)

    jobs = service.jobs(sweep_id)
    assert all(j.status == JobStatus.succeeded and j.attempts == 1 for j in jobs)
    [run] = service.runs(sweep_id)
    assert run.status == RunStatus.succeeded
    metrics = service.metrics(run.id)
    assert {"dataset_trajectories", "loss", "success_rate"} <= set(metrics)  # every stage's, in SQL

    [tracked] = mlflow_runs(service, sweep_id)  # created once MLflow answered, never duplicated
    assert tracked.info.run_id == run.mlflow_run_id and tracked.data.tags[RUN_KEY_TAG] == str(run.id)
    history = service.mlflow().get_metric_history(run.mlflow_run_id, "train/loss")
    assert sorted(m.step for m in history) == list(range(steps))  # the logger caught up after the cut
    assert tracked.data.metrics["eval/success_rate"] == metrics["success_rate"]
    assert "dataset_trajectories" not in tracked.data.metrics  # that stage ran while MLflow was away


def test_training_killed_by_sigkill_is_retried_resumes_and_matches_an_uninterrupted_run(local_ray, service):
    """kill -9 of the training worker twice: Ray retries the task once by itself, the second death
    fails the attempt and the queue retries the job; each time training resumes from its latest
    checkpoint, and the final metrics equal those of an uninterrupted run (exact on CPU)."""
    from tests.workers.test_tasks import task_processes

    scheduler = Scheduler(service.db, service.settings, SchedulerConfig(worker_id="e2e-kill"))
    text = sweep_yaml("kill", data={"image_size": 32},
                      train={"steps": 300, "batch_size": 16, "log_every": 10, "checkpoint_every": 20})
    with TestClient(create_app(service.settings, services=[scheduler], db=service.db)) as client:
        sweep_id = submit(client, service, text)
        [train] = [j for j in service.jobs(sweep_id) if j.stage == Stage.train]
        staging = open_store(service.settings.artifact_root).staging(f"checkpoint/{train.key}")
        killed_at = None
        for _ in range(2):
            deadline = time.monotonic() + SWEEP_TIMEOUT_S
            while (latest := latest_checkpoint(staging)) is None or latest == killed_at:
                assert time.monotonic() < deadline, "no new checkpoint appeared"
                time.sleep(0.02)
            [pid] = task_processes("train_stage")
            os.kill(pid, signal.SIGKILL)
            killed_at = latest
        assert scheduler.run_until_idle(SWEEP_TIMEOUT_S)

    [train] = [j for j in service.jobs(sweep_id) if j.stage == Stage.train]
    assert train.status == JobStatus.succeeded and train.attempts == 2  # the queue retried it once
    assert train.result["details"]["resumed_from"] is not None
    [run] = service.runs(sweep_id)
    assert run.status == RunStatus.succeeded
    [collect] = [j for j in service.jobs(sweep_id) if j.stage == Stage.collect]
    straight = ray.get(run_train.options(**ray_options(train.resources)).remote(
        train.payload, "uninterrupted", collect.key, service.settings.artifact_root))
    assert straight["details"]["resumed_from"] is None
    assert train.result["step"] == straight["step"] == 300
    assert train.result["metrics"] == straight["metrics"]
    assert service.metrics(run.id)["loss"] == straight["metrics"]["loss"]
