"""The scheduler's MLflow bookkeeping (`RunTracking`) without MLflow or Ray running."""

from __future__ import annotations

import threading

import sqlalchemy as sa

from hjepa_core.configs.stages import StageSpec
from hjepa_core.configs.sweep import SweepSpec
from service.tables import Run
from service.jobs.run_records import RunRecords
from service.jobs.run_tracking import RunTracking, run_name
from service.sweeps import submit_sweep
from service.settings import SchedulerConfig
from service.jobs.states import RunStatus
from tests.service.helpers import make_user, plan, submit
from workers.tracking import STUDY_TAG, client_for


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


STUDY_SWEEP = ("name: levels2\nstudy: scaling-2026\nbase: {task: reach, model: {levels: 2}}\n"
               "grid: {model.preset: [nano, micro], data.fraction: [0.5, 1.0], train.lr: [0.001, 0.0003]}\nseeds: [0, 3]\n")


def test_a_run_is_tracked_with_its_cell_as_name_its_owner_as_user_and_its_sweep_described(db, settings, tmp_path):
    owner, _ = make_user(db, "alice")
    stored = submit_sweep(db, owner, SweepSpec.from_text(STUDY_SWEEP), settings)
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    tracking = RunTracking(RunRecords(db), uri, SchedulerConfig(_env_file=None))
    try:
        target = tracking.prepare(stored.run_ids).result(timeout=120)
    finally:
        tracking.close()
    client = client_for(uri)
    runs = [client.get_run(run_id) for run_id in target["run_ids"]]
    names = [run.info.run_name for run in runs]
    assert len(set(names)) == len(runs) == 16  # unique within the sweep
    assert names[:3] == ["nano L2 D0.5 lr=0.001 s0", "nano L2 D0.5 lr=0.001 s3", "nano L2 D0.5 lr=0.0003 s0"]
    assert all(run.data.tags["mlflow.user"] == "alice" and run.data.tags[STUDY_TAG] == "scaling-2026" for run in runs)
    experiment = client.get_experiment(runs[0].info.experiment_id)
    assert experiment.tags["mlflow.experimentKind"] == "custom_model_development"
    assert experiment.tags["mlflow.note.content"].startswith(
        f"**levels2** (sweep {stored.sweep_id}, submitted by alice, 16 runs)")
    assert experiment.tags[STUDY_TAG] == "scaling-2026"


def test_run_names_tell_any_two_grid_values_apart():
    spec = {"model": {"preset": "micro", "levels": 2}, "data": {"fraction": 1.0}}
    assert run_name(spec, {}, 3) == "micro L2 D1.0 s3"
    assert run_name(spec, {"model.levels": 3, "data.fraction": 0.25}, 0) == "micro L3 D0.25 s0"
    assert run_name({"model": {"preset": None, "levels": 1}, "data": {"fraction": 0.5}}, {}, 1) == "L1 D0.5 s1"  # explicit sizes
    values = ["1", 1, 1.0, True, "true", "two words", [1, 2], {"a": 1}, None]  # distinct as JSON: a grid allows them
    shown = [run_name(spec, {"env.mode": value}, 0) for value in values]
    assert len(set(shown)) == len(values), shown
    assert run_name(spec, {"train.lr": 0.1, "planner.lr": 0.2}, 0) == "micro L2 D1.0 train.lr=0.1 planner.lr=0.2 s0"
