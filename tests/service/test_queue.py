"""The durable job queue on PostgreSQL and SQLite: claiming, leases, retries, fair share."""

from __future__ import annotations

import threading
from collections import Counter

import pytest
import sqlalchemy as sa

from service.tables import Job, Metric, Run
from service.jobs.queue import LOG_TAIL_CHARS, ArtifactRecord, JobQueue, backoff_seconds, fair_share_order
from service.settings import Settings
from service.jobs.states import JobStatus, RunStatus
from tests.service.helpers import Clock, chain, make_user, plan, submit

SETTINGS = Settings(lease_seconds=30, max_attempts=3, backoff_base_seconds=10, backoff_max_seconds=100)


def statuses(db, model=Job):
    with db.read() as session:
        return {row.id: row.status for row in session.scalars(sa.select(model))}


def test_dependencies_release_in_order_and_runs_follow(db):
    alice, _ = make_user(db, "alice")
    stored = submit(db, alice, plan([chain("d", seed=s) for s in range(2)]))
    queue = JobQueue(db, SETTINGS)

    collect = queue.claim("w", n=10)
    assert [j.stage for j in collect] == ["collect"]  # training waits for its data
    assert collect[0].run_ids == tuple(stored.run_ids)
    assert set(statuses(db, Run).values()) == {RunStatus.running}

    dataset = ArtifactRecord(name="dataset", kind="dataset", uri="file:///tmp/d", checksum="sha256:00", size_bytes=3)
    assert queue.complete(collect[0].id, {"manifest": "m"}, [dataset])
    train = queue.claim("w", n=10)
    assert sorted(j.stage for j in train) == ["train", "train"]
    assert train[0].upstream["collect"]["artifacts"][0]["uri"] == "file:///tmp/d"

    for job in train:
        assert queue.complete(job.id, {})
    for job in queue.claim("w", n=10):
        assert job.stage == "evaluate"
        assert queue.complete(job.id, {"metrics": {"success_rate": 0.5}})
    assert set(statuses(db, Run).values()) == {RunStatus.succeeded}
    with db.read() as session:
        assert session.scalar(sa.select(sa.func.count()).select_from(Metric)) == 2  # one per run


def test_completion_records_result_log_tail_and_lease_end(db):
    alice, _ = make_user(db, "alice")
    submit(db, alice, plan([chain("d")]))
    queue = JobQueue(db, SETTINGS)
    [first] = queue.claim("w")
    assert queue.heartbeat(first.id, "w", log_tail="shards 2/2")
    assert queue.complete(first.id, {"manifest": "m"})  # no log tail given: the heartbeat's stays
    [second] = queue.claim("w")
    long_tail = "x" * LOG_TAIL_CHARS + "succeeded"
    assert queue.complete(second.id, {"metrics": {"loss": 0.25}, "step": 7}, worker_id="w", log_tail=long_tail)
    assert not queue.complete(second.id, {"manifest": "again"}, worker_id="w")  # already final
    with db.read() as session:
        done = {job.id: job for job in session.scalars(sa.select(Job).where(Job.id.in_([first.id, second.id])))}
        metrics = session.execute(sa.select(Metric.key, Metric.step, Metric.value)).all()
    assert done[first.id].log_tail == "shards 2/2" and done[first.id].result == {"manifest": "m"}
    assert done[second.id].log_tail == long_tail[-LOG_TAIL_CHARS:]
    assert done[second.id].result == {"metrics": {"loss": 0.25}, "step": 7}
    for job in done.values():
        assert job.status == JobStatus.succeeded and job.lease_expires_at is None and job.finished_at is not None
    assert metrics == [("loss", 7, 0.25)]


@pytest.mark.parametrize("claimers", [6])
def test_concurrent_claimers_never_receive_the_same_job(db, claimers):
    alice, _ = make_user(db, "alice")
    bob, _ = make_user(db, "bob")
    submit(db, alice, plan([chain(f"a{i}") for i in range(40)]))
    submit(db, bob, plan([chain(f"b{i}") for i in range(20)]))
    queue = JobQueue(db, SETTINGS)
    received: list[int] = []
    lock = threading.Lock()
    start = threading.Barrier(claimers)
    errors: list[BaseException] = []

    def claimer(worker: int) -> None:
        try:
            start.wait()
            while True:
                jobs = queue.claim(f"w{worker}", n=1 + worker % 3)
                if not jobs:
                    return
                with lock:
                    received.extend(j.id for j in jobs)
        except BaseException as error:  # surfaced below, in the test thread
            errors.append(error)

    threads = [threading.Thread(target=claimer, args=(i,)) for i in range(claimers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    duplicates = [job for job, count in Counter(received).items() if count > 1]
    assert duplicates == []
    assert len(received) == 60  # every ready (collect) job, each exactly once
    with db.read() as session:
        assert session.scalar(sa.select(sa.func.count()).where(Job.status == JobStatus.leased)) == 60


def test_expired_lease_is_requeued_and_the_old_worker_is_fenced_off(db):
    alice, _ = make_user(db, "alice")
    submit(db, alice, plan([chain("d")]))
    clock = Clock()
    queue = JobQueue(db, SETTINGS, clock=clock)
    [job] = queue.claim("w1", lease_s=10)
    clock.advance(5)
    assert queue.heartbeat(job.id, "w1", lease_s=10)  # renewed: now expires at +15
    clock.advance(9)
    assert queue.requeue_expired() == []
    clock.advance(7)
    assert queue.requeue_expired() == [job.id]
    assert statuses(db)[job.id] == JobStatus.queued

    assert not queue.heartbeat(job.id, "w1")  # the lost worker learns to stop
    [again] = queue.claim("w2")
    assert (again.id, again.attempt) == (job.id, 2)
    assert not queue.complete(job.id, {}, worker_id="w1")
    assert queue.complete(job.id, {}, worker_id="w2")
    assert statuses(db)[job.id] == JobStatus.succeeded


def test_retryable_failure_backs_off_then_fails_for_good_and_marks_dependants(db):
    alice, _ = make_user(db, "alice")
    stored = submit(db, alice, plan([chain("d")]), max_attempts=2)
    clock = Clock()
    queue = JobQueue(db, SETTINGS, clock=clock)
    [job] = queue.claim("w")
    assert queue.fail(job.id, "worker OOM", retryable=True) == JobStatus.queued
    assert queue.claim("w") == []  # backing off for backoff_seconds(1) = 10 s
    clock.advance(backoff_seconds(1, 10, 100) + 1)
    [job] = queue.claim("w")
    assert job.attempt == 2
    assert queue.fail(job.id, "worker OOM again", retryable=True) == JobStatus.failed  # out of attempts
    assert sorted(statuses(db).values()) == [JobStatus.failed, JobStatus.upstream_failed, JobStatus.upstream_failed]
    assert statuses(db, Run)[stored.run_ids[0]] == RunStatus.failed


def test_backoff_doubles_up_to_a_cap():
    assert backoff_seconds(1, 5, 60) == 5 and backoff_seconds(3, 5, 60) == 20 and backoff_seconds(9, 5, 60) == 60


def test_non_retryable_failure_is_final(db):
    alice, _ = make_user(db, "alice")
    submit(db, alice, plan([chain("d")]))
    queue = JobQueue(db, SETTINGS)
    [job] = queue.claim("w")
    assert queue.fail(job.id, "bad spec", retryable=False) == JobStatus.failed
    with db.read() as session:
        assert session.get(Job, job.id).error == "bad spec"


def test_attempts_are_capped_across_expired_leases(db):
    alice, _ = make_user(db, "alice")
    submit(db, alice, plan([chain("d")]), max_attempts=2)
    clock = Clock()
    queue = JobQueue(db, SETTINGS, clock=clock)
    for _ in range(2):
        [job] = queue.claim("w", lease_s=1)
        clock.advance(2)
        queue.requeue_expired()
    assert statuses(db)[job.id] == JobStatus.failed
    assert queue.claim("w") == []


def test_fair_share_one_members_thousand_jobs_do_not_starve_anothers_five(db):
    alice, _ = make_user(db, "alice")
    bob, _ = make_user(db, "bob")
    submit(db, alice, plan([chain(f"a{i}")[:1] for i in range(1000)]))
    submit(db, bob, plan([chain(f"b{i}")[:1] for i in range(5)]))  # later, same priority
    queue = JobQueue(db, SETTINGS)
    owners = [j.owner_id for j in queue.claim("w", n=4)] + [queue.claim("w")[0].owner_id for _ in range(6)]
    assert owners.count(bob.id) == 5  # all of bob's jobs among the first ten claims
    assert owners[:2] in ([alice.id, bob.id], [bob.id, alice.id])


def test_priority_orders_one_owners_jobs_then_age(db):
    alice, _ = make_user(db, "alice")
    low = submit(db, alice, plan([chain("low")[:1]], priority=0))
    high = submit(db, alice, plan([chain("high")[:1]], priority=5))
    queue = JobQueue(db, SETTINGS)
    first, second = queue.claim("w"), queue.claim("w")
    assert first[0].priority == 5 and second[0].priority == 0
    assert (first[0].run_ids, second[0].run_ids) == (tuple(high.run_ids), tuple(low.run_ids))


def test_fair_share_order_counts_running_jobs_first():
    class J:
        def __init__(self, id, priority=0):
            self.id, self.priority, self.created_at = id, priority, id
            self.num_cpus, self.num_gpus, self.memory_mb = 1.0, 0.0, 0

    busy = {1: [J(1, priority=9), J(2)], 2: [J(3)], 3: [J(4, priority=1), J(5)]}
    order = fair_share_order(busy, active={1: 3, 2: 1}, n=5)
    # owner 3 has nothing running, owner 2 one, owner 1 three: 3, then 2 and 3 tie at one
    # (3's next job has the lower priority, so 2's goes first), then 3 again, then 1.
    assert [j.id for j in order] == [4, 3, 5, 1, 2]
    assert [j.id for j in fair_share_order(busy, {}, n=5, capacity={"num_cpus": 2})] == [1, 4]


def test_claim_respects_free_resources(db):
    alice, _ = make_user(db, "alice")
    submit(db, alice, plan([chain("d", gpus=1.0)]))
    queue = JobQueue(db, SETTINGS)
    queue.complete(queue.claim("w")[0].id, {})
    assert queue.claim("cpu-only", resources={"num_gpus": 0}) == []  # training needs a GPU
    [train] = queue.claim("gpu", resources={"num_cpus": 4, "num_gpus": 1, "memory_mb": 8192})
    assert train.resources == {"num_cpus": 2.0, "num_gpus": 1.0, "memory_mb": 4096}
    with pytest.raises(ValueError, match="resources"):
        queue.claim("w", resources={"gpus": 1})


def test_tickets_carry_every_upstream_artifact_in_order_and_none_when_there_are_none(db):
    alice, _ = make_user(db, "alice")
    submit(db, alice, plan([chain("d")]))
    queue = JobQueue(db, SETTINGS)
    [collect] = queue.claim("w")
    assert collect.upstream == {}
    shards = [ArtifactRecord(name=f"shard-{i}", kind="shard", uri=f"file:///tmp/s{i}", checksum=f"sha256:{i}",
                             size_bytes=i) for i in (2, 0, 1)]
    queue.complete(collect.id, {"manifest": "m"}, shards)
    [train] = queue.claim("w")
    assert train.upstream["collect"]["result"] == {"manifest": "m"}
    assert [a["name"] for a in train.upstream["collect"]["artifacts"]] == ["shard-2", "shard-0", "shard-1"]
    assert train.upstream["collect"]["artifacts"][0] == {"name": "shard-2", "kind": "shard", "uri": "file:///tmp/s2",
                                                         "checksum": "sha256:2", "size_bytes": 2}
    queue.complete(train.id, {"checkpoint": "c"})  # no artifacts at all
    [evaluate] = queue.claim("w")
    assert evaluate.upstream == {"train": {"job_id": train.id, "key": train.key, "result": {"checkpoint": "c"},
                                           "artifacts": []}}


def test_adopt_renews_a_workers_leases_and_returns_its_tickets(db):
    alice, _ = make_user(db, "alice")
    submit(db, alice, plan([chain(f"d{i}") for i in range(3)]))
    clock = Clock()
    queue = JobQueue(db, SETTINGS, clock=clock)
    mine = queue.claim("w1", n=2, lease_s=10)
    [other] = queue.claim("w2", lease_s=10)
    clock.advance(8)
    adopted = queue.adopt("w1", lease_s=10)  # a restarted w1 takes its jobs back
    assert [job.id for job in adopted] == sorted(job.id for job in mine)
    assert [job.run_ids for job in adopted] == [job.run_ids for job in sorted(mine, key=lambda job: job.id)]
    assert all(job.attempt == 1 and job.worker_id == "w1" for job in adopted)  # not a new attempt
    clock.advance(5)  # past the first lease, within the renewed one
    assert queue.requeue_expired() == [other.id]
    assert {i: s for i, s in statuses(db).items() if i in {j.id for j in mine}} == {j.id: JobStatus.running for j in mine}
    assert queue.adopt("nobody") == []


def test_runs_live_counts_only_the_given_sweeps_until_their_runs_are_final(db):
    from service.sweep_progress import runs_live

    alice, _ = make_user(db, "alice")
    first = submit(db, alice, plan([chain("d", seed=s) for s in range(2)], name="first"))
    other = submit(db, alice, plan([chain("e")], name="other"))
    queue = JobQueue(db, SETTINGS)
    assert runs_live(db, [first.sweep_id]) == 2 and runs_live(db, [first.sweep_id, other.sweep_id]) == 3
    while jobs := queue.claim("w", n=10):
        for job in jobs:
            if not set(job.run_ids) & set(other.run_ids):  # the other sweep's jobs stay leased
                queue.complete(job.id, {})
    assert runs_live(db, [first.sweep_id]) == 0  # the shared collect, both trainings, both evaluations
    assert runs_live(db, [other.sweep_id]) == 1 and runs_live(db, []) == 0
    from service.sweep_progress import job_statuses

    assert job_statuses(db, [first.sweep_id]) == {"succeeded": 5}  # one collect shared by both runs: distinct jobs
    assert job_statuses(db, [other.sweep_id]) == {"leased": 1, "blocked": 2}  # its collect, and what waits on it
