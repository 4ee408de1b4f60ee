"""Dedup of stage work across sweeps and owners, cancellation and retry-failed (both databases)."""

from __future__ import annotations

import sqlalchemy as sa

from service import control
from service.tables import Job, Metric, Run, RunJob, Sweep
from service.jobs.queue import JobQueue
from service.settings import Settings
from service.jobs.states import JobStatus, RunStatus
from tests.service.helpers import chain, make_user, plan, submit

SETTINGS = Settings(max_attempts=1)


def job_status(db) -> dict[tuple[str, int], JobStatus]:
    """(stage, job id) -> status."""
    with db.read() as session:
        return {(j.stage.value, j.id): j.status for j in session.scalars(sa.select(Job))}


def run_status(db, run_ids) -> list[RunStatus]:
    with db.read() as session:
        return [session.get(Run, r).status for r in run_ids]


def jobs_of(db, run_id) -> dict[str, int]:
    with db.read() as session:
        return {rj.stage.value: rj.job_id for rj in session.scalars(sa.select(RunJob).where(RunJob.run_id == run_id))}


def test_identical_stage_work_is_one_job_across_sweeps_and_owners(db):
    alice, _ = make_user(db, "alice")
    bob, _ = make_user(db, "bob")
    first = submit(db, alice, plan([chain("d", seed=0), chain("d", seed=1)]))
    second = submit(db, bob, plan([chain("d", seed=1), chain("d", seed=2)]))
    assert (first.jobs_created, first.jobs_reused) == (5, 0)
    assert (second.jobs_created, second.jobs_reused) == (2, 3)  # shares the dataset and seed 1's work
    counts = {stage: sum(1 for s, _ in job_status(db) if s == stage) for stage in ("collect", "train", "evaluate")}
    assert counts == {"collect": 1, "train": 3, "evaluate": 3}
    assert jobs_of(db, first.run_ids[1]) == jobs_of(db, second.run_ids[0])  # alice's seed 1 is bob's seed 1
    assert jobs_of(db, first.run_ids[0])["collect"] == jobs_of(db, second.run_ids[1])["collect"]
    again = submit(db, alice, plan([chain("d", seed=0)]))
    assert again.jobs_created == 0 and len(job_status(db)) == 7


def test_cancelling_a_sweep_keeps_work_another_live_run_needs(db):
    alice, _ = make_user(db, "alice")
    bob, _ = make_user(db, "bob")
    mine = submit(db, alice, plan([chain("d", seed=0), chain("d", seed=1)]))
    theirs = submit(db, bob, plan([chain("d", seed=1)]))
    shared_collect = jobs_of(db, theirs.run_ids[0])["collect"]
    with db.write() as session:
        outcome = control.cancel_sweep(session, session.get(Sweep, mine.sweep_id))
    assert outcome.runs == 2 and outcome.jobs == 2  # seed 0's train and evaluate; seed 1's are bob's too
    assert run_status(db, mine.run_ids) == [RunStatus.cancelled] * 2
    assert run_status(db, theirs.run_ids) == [RunStatus.queued]
    status = job_status(db)
    assert status[("collect", shared_collect)] == JobStatus.queued
    assert all(status[(stage, j)] in (JobStatus.queued, JobStatus.blocked)
               for stage, j in jobs_of(db, theirs.run_ids[0]).items())

    with db.write() as session:
        outcome = control.cancel_sweep(session, session.get(Sweep, theirs.sweep_id))
    assert outcome.jobs == 3
    assert set(job_status(db).values()) == {JobStatus.cancelled}


def test_cancelled_leased_job_stops_its_worker(db):
    alice, _ = make_user(db, "alice")
    stored = submit(db, alice, plan([chain("d")]))
    queue = JobQueue(db, SETTINGS)
    [job] = queue.claim("w")
    assert queue.heartbeat(job.id, "w")
    with db.write() as session:
        assert control.cancel_runs(session, stored.run_ids).jobs == 3
    assert not queue.heartbeat(job.id, "w")
    assert not queue.complete(job.id, {})
    assert queue.fail(job.id, "interrupted") is None


def test_cancel_job_takes_its_dependants_and_marks_the_runs(db):
    alice, _ = make_user(db, "alice")
    stored = submit(db, alice, plan([chain("d", seed=0), chain("d", seed=1)]))
    collect = jobs_of(db, stored.run_ids[0])["collect"]
    with db.write() as session:
        assert control.live_run_owners(session, collect) == {alice.id}
        outcome = control.cancel_job(session, session.get(Job, collect))
    assert outcome.jobs == 5 and outcome.runs == 2
    assert run_status(db, stored.run_ids) == [RunStatus.cancelled] * 2


def finish_all(queue: JobQueue, fail_seed: int | None = None, fail_stage: str = "evaluate") -> None:
    """Run every job to the end; the `fail_stage` job of seed `fail_seed` fails for good."""
    while jobs := queue.claim("w", n=10):
        for job in jobs:
            if job.stage == fail_stage and job.payload.get("seed", 0) == fail_seed:
                queue.fail(job.id, "diverged", retryable=False)
            else:
                queue.complete(job.id, {})


def test_retry_failed_requeues_only_the_failed_cells(db):
    alice, _ = make_user(db, "alice")
    stored = submit(db, alice, plan([chain("d", seed=s) for s in range(3)]))
    queue = JobQueue(db, SETTINGS)
    finish_all(queue, fail_seed=1)
    assert run_status(db, stored.run_ids) == [RunStatus.succeeded, RunStatus.failed, RunStatus.succeeded]
    before = job_status(db)

    with db.write() as session:
        outcome = control.retry_sweep(session, session.get(Sweep, stored.sweep_id))
    assert (outcome.runs, outcome.jobs) == (1, 1)
    after = job_status(db)
    failed_eval = ("evaluate", jobs_of(db, stored.run_ids[1])["evaluate"])
    assert after[failed_eval] == JobStatus.queued
    assert {k: v for k, v in after.items() if k != failed_eval} == {k: v for k, v in before.items() if k != failed_eval}
    assert run_status(db, stored.run_ids)[1] == RunStatus.running  # its data and model are kept

    finish_all(queue)
    assert run_status(db, stored.run_ids) == [RunStatus.succeeded] * 3


def test_retry_failed_also_requeues_upstream_failed_dependants(db):
    alice, _ = make_user(db, "alice")
    stored = submit(db, alice, plan([chain("d", seed=s) for s in range(2)]))
    queue = JobQueue(db, SETTINGS)
    finish_all(queue, fail_seed=0, fail_stage="train")
    jobs = jobs_of(db, stored.run_ids[0])
    assert job_status(db)[("evaluate", jobs["evaluate"])] == JobStatus.upstream_failed
    with db.write() as session:
        assert control.retry_failed(session, stored.run_ids).jobs == 2
    status = job_status(db)
    assert (status[("train", jobs["train"])], status[("evaluate", jobs["evaluate"])]) == (JobStatus.queued,
                                                                                          JobStatus.blocked)
    finish_all(queue)
    assert run_status(db, stored.run_ids) == [RunStatus.succeeded] * 2


def test_resubmitting_failed_work_revives_it(db):
    alice, _ = make_user(db, "alice")
    first = submit(db, alice, plan([chain("d")]), max_attempts=1)
    queue = JobQueue(db, SETTINGS)
    finish_all(queue, fail_seed=0, fail_stage="collect")
    assert run_status(db, first.run_ids) == [RunStatus.failed]
    second = submit(db, alice, plan([chain("d")]))
    assert second.jobs_created == 0
    assert run_status(db, second.run_ids) == [RunStatus.queued]
    assert run_status(db, first.run_ids) == [RunStatus.queued]  # the same work: it is alive again too


def test_shared_work_runs_at_the_highest_priority_asking_for_it(db):
    alice, _ = make_user(db, "alice")
    bob, _ = make_user(db, "bob")
    low = submit(db, alice, plan([chain("d", seed=0)], priority=0))
    submit(db, bob, plan([chain("d", seed=1)], priority=7))
    with db.read() as session:
        collect = session.get(Job, jobs_of(db, low.run_ids[0])["collect"])
        train = session.get(Job, jobs_of(db, low.run_ids[0])["train"])
    assert (collect.priority, train.priority) == (7, 0)  # only the shared dataset is raised


def test_a_new_run_of_finished_work_gets_its_metrics(db):
    alice, _ = make_user(db, "alice")
    bob, _ = make_user(db, "bob")
    first = submit(db, alice, plan([chain("d", seed=0)]))
    queue = JobQueue(db, SETTINGS)
    results = {"collect": {"metrics": {"dataset_bytes": 10}},
               "train": {"metrics": {"loss": 0.5}, "step": 20},
               "evaluate": {"metrics": {"success_rate": 0.75}, "step": 3}}
    while jobs := queue.claim("w"):
        assert queue.complete(jobs[0].id, results[jobs[0].stage])
    # bob asks for the same work plus a new seed: his first run is done at once, with the numbers
    second = submit(db, bob, plan([chain("d", seed=0), chain("d", seed=1)]))
    assert run_status(db, second.run_ids) == [RunStatus.succeeded, RunStatus.running]  # its data is ready

    def metrics(run_id):
        with db.read() as session:
            return sorted((m.key, m.step, m.value) for m in session.scalars(sa.select(Metric).where(Metric.run_id == run_id)))

    expected = [("dataset_bytes", 0, 10.0), ("loss", 20, 0.5), ("success_rate", 3, 0.75)]
    assert metrics(first.run_ids[0]) == expected
    assert metrics(second.run_ids[0]) == expected
    assert metrics(second.run_ids[1]) == [("dataset_bytes", 0, 10.0)]  # only the shared dataset is finished
