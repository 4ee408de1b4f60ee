"""Compute accounting in the stage bodies, without Ray: each stage reports its wall,
CPU and GPU seconds in its result (a collection its shards' and its finalize's), training its FLOPs
among its metrics, all logged once to MLflow under compute/; a repeated delivery returns the first's."""

from __future__ import annotations

import json

import pytest

from hjepa_core.compute import FLOPS_PER_STEP, FLOPS_TOTAL, Compute
from hjepa_core.configs.train import TrainSpec
from hjepa_core.training import train
from workers.artifacts import open_store
from workers.metric_names import COMPUTE, COMPUTE_NAMES, compute_name, stored_name, tracked_name
from workers.tasks import (
    SHARD_COMPUTE_FILE,
    collect_shard_stage,
    evaluate_stage,
    finalize_collect_stage,
    train_stage,
)
from workers.tracking import client_for
from tests.workers.test_tasks import COLLECT, EVALUATE, TRAIN, tracking  # noqa: F401 - a fixture: one MLflow run


@pytest.fixture(scope="module")
def stages(tmp_path_factory, tracking):
    """collect (two shards) -> train -> evaluate, as plain functions on one store."""
    uri = tmp_path_factory.mktemp("artifacts").as_uri()
    shards = [collect_shard_stage(COLLECT, "c", i, uri) for i in range(2)]
    collected = finalize_collect_stage(COLLECT, "c", uri, tracking)
    trained = train_stage(TRAIN, "t", "c", uri, tracking)
    evaluated = evaluate_stage(EVALUATE, "e", "t", uri, tracking)
    return uri, shards, collected, trained, evaluated


def positive(compute: dict) -> bool:
    return compute["wall_s"] > 0 and compute["cpu_s"] > 0 and compute["gpu_s"] == 0.0  # CPU only here


def test_every_stage_reports_what_it_cost(stages):
    _, shards, collected, trained, evaluated = stages
    assert all(positive(s["compute"]) for s in shards)
    assert all(positive(r["compute"]) for r in (collected, trained, evaluated))
    # a collection is its shards and its finalize
    shard_total = Compute.total([Compute.from_dict(s["compute"]) for s in shards])
    assert collected["compute"]["cpu_s"] > shard_total.cpu_s and collected["compute"]["wall_s"] > shard_total.wall_s
    assert collected["details"]["compute_shards"] == 2


def test_training_reports_its_flops_as_metrics_and_its_seconds_from_its_checkpoint(stages):
    uri, _, _, trained, _ = stages
    metrics = trained["metrics"]
    assert metrics[FLOPS_PER_STEP] > 0 and metrics[FLOPS_TOTAL] == trained["step"] * metrics[FLOPS_PER_STEP]
    from hjepa_core.training import read_checkpoint

    recorded = read_checkpoint(open_store(uri).open_dir("checkpoint/t") / "final.pt")["compute"]
    assert trained["compute"] == Compute.from_dict(recorded).to_dict()  # one source: the trainer's record


def test_a_repeated_delivery_returns_the_first_ones_compute(stages):
    uri, shards, collected, trained, evaluated = stages
    assert finalize_collect_stage(COLLECT, "c", uri)["compute"] == collected["compute"]
    assert train_stage(TRAIN, "t", "c", uri)["compute"] == trained["compute"]
    assert evaluate_stage(EVALUATE, "e", "t", uri)["compute"] == evaluated["compute"]


def test_a_shard_found_done_keeps_the_compute_of_the_delivery_that_collected_it(tmp_path):
    uri = tmp_path.as_uri()
    first = collect_shard_stage(COLLECT, "again", 0, uri)
    record = open_store(uri).staging("dataset/again") / SHARD_COMPUTE_FILE.format(index=0)
    assert json.loads(record.read_text()) == first["compute"]
    assert collect_shard_stage(COLLECT, "again", 0, uri)["compute"] == first["compute"]  # found done: not redone


def test_a_resumed_training_counts_both_attempts(stages, tmp_path):
    uri = stages[0]
    store = open_store(uri)
    stopped = train(TrainSpec.model_validate(TRAIN), store.open_dir("dataset/c"), store.staging("checkpoint/r"),
                    stop_after=2)
    from hjepa_core.training import read_checkpoint

    before = read_checkpoint(stopped)["compute"]
    resumed = train_stage(TRAIN, "r", "c", uri)
    assert resumed["details"]["resumed_from"] == stopped.name
    assert resumed["compute"]["cpu_s"] > before["cpu_s"] and resumed["compute"]["wall_s"] > before["wall_s"]
    assert resumed["metrics"][FLOPS_TOTAL] == stages[3]["metrics"][FLOPS_TOTAL]  # the same steps


def test_mlflow_shows_each_stages_compute_under_compute(stages, tracking):
    _, _, collected, trained, evaluated = stages
    logged = client_for(tracking["tracking_uri"]).get_run(tracking["run_ids"][0]).data.metrics
    for stage, result in (("collect", collected), ("train", trained), ("evaluate", evaluated)):
        for field, value in result["compute"].items():
            assert logged[f"compute/{stage}_{field}"] == pytest.approx(value, rel=1e-6), (stage, field)
    assert logged["compute/flops_total"] == trained["metrics"][FLOPS_TOTAL]
    assert logged["compute/flops_per_step"] == trained["metrics"][FLOPS_PER_STEP]
    assert "train/flops_total" not in logged and "eval/evaluate_wall_s" not in logged


@pytest.mark.parametrize("stage", ["collect", "train", "evaluate"])
def test_compute_names_map_both_ways(stage):
    for field in ("wall_s", "cpu_s", "gpu_s"):
        bare = compute_name(stage, field)
        assert bare in COMPUTE_NAMES and tracked_name(stage, bare) == COMPUTE + bare
        assert stored_name(COMPUTE + bare) == bare
    assert tracked_name("train", FLOPS_TOTAL) == "compute/flops_total" and stored_name("compute/flops_total") == FLOPS_TOTAL
    assert tracked_name("train", "loss") == "train/loss"  # the stage's other metrics keep their namespace
