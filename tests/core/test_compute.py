"""Compute accounting in the science package: the meter, the FLOP counter, what the
trainer records in its checkpoints (over a resume too), and the fitter with compute C as its factor."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from hjepa_core.compute import FLOPS_PER_STEP, FLOPS_TOTAL, Compute, ComputeMeter, count_flops, measured
from hjepa_core.configs.data import CollectSpec
from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.model import ModelConfig
from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.configs.train import TrainConfig, TrainSpec
from hjepa_core.data import collect, open_dataset
from hjepa_core.scaling import COMPUTE_FACTOR, FACTOR_METRICS, fit_scaling_law
from hjepa_core.training import Trainer, read_checkpoint, train
from tests.core.test_training import one_thread  # noqa: F401 - autouse fixture: one intra-op thread


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """A small state-mode Reach collection (no rendering: fast)."""
    out = tmp_path_factory.mktemp("data") / "reach"
    collect(CollectSpec(env=EnvConfig(task="reach", obs_mode="state", episode_steps=30), trajectories=6,
                        shard_size=6), out)
    return out


def spec(steps: int, **fields) -> TrainSpec:
    return TrainSpec(model=ModelConfig(preset="nano", obs_mode="state"),
                     train=TrainConfig(steps=steps, batch_size=8, log_every=10, device="cpu", **fields), seed=2)


# ---------------------------------------------------------------- the meter


def busy(seconds: float) -> float:
    end, x = __import__("time").process_time() + seconds, 0.0
    while __import__("time").process_time() < end:
        x += 1.0
    return x


def test_the_meter_measures_wall_and_cpu_time_and_counts_gpu_seconds_by_device():
    meter = ComputeMeter()
    busy(0.05)
    on_cpu, on_two_gpus = meter.read(), meter.read(gpus=2)
    assert on_cpu.wall_s >= 0.05 and on_cpu.cpu_s >= 0.045 and on_cpu.gpu_s == 0.0
    assert on_two_gpus.gpu_s == pytest.approx(2 * on_two_gpus.wall_s)
    _, used = measured(lambda: busy(0.02), gpus=lambda: 1)
    assert used.cpu_s >= 0.015 and used.gpu_s == used.wall_s


def test_compute_adds_and_round_trips_and_reads_old_records_as_zero():
    total = Compute(1.0, 2.0, 0.5) + Compute(0.5, 1.0, 0.0)
    assert total == Compute(1.5, 3.0, 0.5) == Compute.total([Compute(1.0, 2.0, 0.5), Compute(0.5, 1.0)])
    assert Compute.from_dict(total.to_dict()) == total
    assert Compute.from_dict(None) == Compute() == Compute.from_dict({"wall_s": None, "cpu_s": True})


def test_count_flops_counts_matrix_products_forward_and_backward_and_changes_nothing():
    torch.manual_seed(0)
    layer = nn.Linear(16, 8, bias=False)
    x = torch.randn(4, 16, requires_grad=True)

    def step():
        layer.zero_grad()
        out = layer(x).square().sum()
        out.backward()
        return out

    counted, flops = count_flops(step)
    plain = step()
    # forward x @ W^T (2 * 4 * 16 * 8), backward: the input's and the weight's gradients (twice that)
    assert flops == 3 * 2 * 4 * 16 * 8
    assert torch.equal(counted, plain)


# ---------------------------------------------------------------- the trainer


def test_checkpoints_record_the_runs_compute_and_flops(dataset, tmp_path):
    final = read_checkpoint(train(spec(4), dataset, tmp_path))
    compute = final["compute"]
    assert compute[FLOPS_PER_STEP] > 0 and compute[FLOPS_TOTAL] == 4 * compute[FLOPS_PER_STEP]
    assert compute["wall_s"] > 0 and compute["cpu_s"] > 0 and compute["gpu_s"] == 0.0  # on CPU


def test_a_resumed_run_adds_its_compute_to_the_checkpoints_and_counts_the_same_flops(dataset, tmp_path):
    stopped = train(spec(4), dataset, tmp_path / "parts", stop_after=2)
    first = read_checkpoint(stopped)["compute"]
    assert first[FLOPS_TOTAL] == 2 * first[FLOPS_PER_STEP]
    resumed = read_checkpoint(train(spec(4), dataset, tmp_path / "parts", resume_from=stopped))["compute"]
    whole = read_checkpoint(train(spec(4), dataset, tmp_path / "whole"))["compute"]
    assert resumed[FLOPS_PER_STEP] == whole[FLOPS_PER_STEP] == first[FLOPS_PER_STEP]
    assert resumed[FLOPS_TOTAL] == whole[FLOPS_TOTAL]
    assert resumed["wall_s"] > first["wall_s"] and resumed["cpu_s"] > first["cpu_s"]


def test_counting_the_first_steps_flops_leaves_the_weights_as_they_were(dataset):
    def trained(count: bool) -> Trainer:  # one after the other: a trainer seeds the global RNGs it draws from
        trainer = Trainer(spec(3), open_dataset(dataset))
        if not count:
            trainer.flops_per_step = 0  # as if counted already: every step runs without the counter
        for _ in range(3):
            trainer.step()
        return trainer

    counted, uncounted = trained(True), trained(False)
    assert counted.flops_per_step > 0
    for (name, a), b in zip(counted.model.state_dict().items(), uncounted.model.state_dict().values(), strict=True):
        assert torch.equal(a, b), name


def test_flops_per_step_grow_with_the_batch(dataset):
    def per_step(batch: int) -> int:
        trainer = Trainer(spec(1).model_copy(update={"train": TrainConfig(steps=1, batch_size=batch, device="cpu")}),
                          open_dataset(dataset))
        trainer.step()
        return trainer.flops_per_step

    small, large = per_step(4), per_step(8)
    assert large == pytest.approx(2 * small, rel=0.05)  # matrix products scale with the rows; a few do not


# ---------------------------------------------------------------- the fitter with C


def test_the_fitter_recovers_a_compute_law_with_c_as_its_factor():
    """1 - success = 0.05 + 40 C^-0.2 over C from 1e11 to 1e15 FLOPs, 5 seeds, rates over 1,000 episodes."""
    rng = np.random.default_rng(0)
    compute = np.repeat(np.logspace(11, 15, 9), 5)
    failure = 0.05 + 40.0 * compute ** -0.2
    success = rng.binomial(1000, 1 - failure) / 1000
    table = {COMPUTE_FACTOR: compute, "success": success, "episodes": np.full(compute.size, 1000.0)}
    fit = fit_scaling_law(table, "success", (COMPUTE_FACTOR,), transform="1-x", episodes="episodes",
                          config=ScalingFitConfig(n_bootstrap=200, seed=0))
    alpha = fit.params["alpha_C"]
    assert alpha.lo <= 0.2 <= alpha.hi and alpha.value == pytest.approx(0.2, abs=0.05)
    assert FACTOR_METRICS[COMPUTE_FACTOR] == FLOPS_TOTAL  # the metric a stored run reports C under
