"""The scheduler's MLflow bookkeeping (`RunTracking`) without MLflow or Ray running."""

from __future__ import annotations

import threading

import sqlalchemy as sa

from hjepa_core.configs.stages import StageSpec
from service.tables import Run
from service.jobs.run_records import RunRecords
from service.jobs.run_tracking import RunTracking
from service.settings import SchedulerConfig
from service.jobs.states import RunStatus
from tests.service.helpers import make_user, plan, submit


def test_known_runs_resolve_at_once_while_the_pool_is_busy(db, tmp_path):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    tracking = RunTracking(RunRecords(db), uri, SchedulerConfig(_env_file=None))
    release = threading.Event()
    tracking.pool.submit(release.wait, 30)  # the single tracking thread is busy creating other runs
    try:
        tracking.known.update({7: "mlflow-7", 8: "mlflow-8"})
        known = tracking.prepare([7, 8])
        assert known.done() and known.result() == {"tracking_uri": uri, "run_ids": ["mlflow-7", "mlflow-8"]}
        unknown = tracking.prepare([7, 9])  # run 9 needs the pool: it waits its turn
        assert not unknown.done()
    finally:
        release.set()
    assert unknown.result(timeout=30) == {"tracking_uri": uri, "run_ids": ["mlflow-7"]}  # 9 is no run row
    tracking.close()


def test_only_final_tracked_runs_have_their_mlflow_run_ended(db, tmp_path, monkeypatch):
    ended = []
    monkeypatch.setattr("service.jobs.run_tracking.finish_run",
                        lambda uri, mlflow_id, succeeded: ended.append((mlflow_id, succeeded)))
    owner, _ = make_user(db, "alice")
    stored = submit(db, owner, plan([[StageSpec.build("evaluate", {"seed": i})] for i in range(4)]))
    done, failed, live, untracked = stored.run_ids
    records = RunRecords(db)
    for run_id in (done, failed, live):
        records.set_mlflow_run_id(run_id, f"mlflow-{run_id}")
    with db.write() as session:
        for run_id, status in ((done, RunStatus.succeeded), (failed, RunStatus.failed), (untracked, RunStatus.failed)):
            session.execute(sa.update(Run).where(Run.id == run_id).values(status=status))

    tracking = RunTracking(records, f"sqlite:///{tmp_path}/mlflow.db", SchedulerConfig(_env_file=None))
    tracking.finish(stored.run_ids)
    tracking.close()  # waits for the pool
    assert sorted(ended) == [(f"mlflow-{done}", True), (f"mlflow-{failed}", False)]  # live and untracked: not ended
