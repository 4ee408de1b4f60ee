"""The scheduler's MLflow bookkeeping (`RunTracking`) without MLflow or Ray running."""

from __future__ import annotations

import threading

from service.queue import JobQueue
from service.scheduler import RunTracking, SchedulerConfig
from service.settings import Settings


def test_known_runs_resolve_at_once_while_the_pool_is_busy(db, tmp_path):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    tracking = RunTracking(db, JobQueue(db, Settings()), uri, SchedulerConfig(_env_file=None))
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
