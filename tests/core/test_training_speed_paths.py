"""The training step's fast paths: the foreach EMA (Eq. 8), the fused AdamW kept across a resume, the
predictor's per-step conditioning split once per rollout, exact state-mode resume, and the state-mode
training benchmark's loop, bound and ratio."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
import torch
from torch import nn

from benchmarks import train as train_bench
from benchmarks import train_versions
from hjepa_core.configs.data import CollectSpec
from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.model import ModelConfig
from hjepa_core.configs.train import CPU_RECIPE_BATCH_SIZE, ProposalFitConfig, TrainConfig, TrainSpec
from hjepa_core.data import collect
from hjepa_core.models import HJEPA
from hjepa_core.training import ema_update, read_checkpoint, train
from hjepa_core.training.optimizer import build_optimizer, load_optimizer_state
from tests.core.test_training import one_thread  # noqa: F401  (autouse: one intra-op thread on shared cores)


@pytest.fixture(scope="module")
def state_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("data") / "push-state"
    env = EnvConfig(task="push", obs_mode="state", episode_steps=30)
    collect(CollectSpec(env=env, trajectories=8, shard_size=4), out)
    return out


class WithBuffer(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.linear = nn.Linear(4, 3)
        self.register_buffer("mean", torch.randn(3))


# ---------------------------------------------------------------- EMA (Eq. 8)


def test_ema_update_moves_every_parameter_and_copies_buffers():
    torch.manual_seed(0)
    online, target = WithBuffer(), WithBuffer()
    before = [p.detach().clone() for p in target.parameters()]
    m = 0.75
    ema_update(target, online, m)
    for t, t0, o in zip(target.parameters(), before, online.parameters()):
        assert torch.allclose(t, m * t0 + (1 - m) * o, atol=1e-7)
        assert not torch.equal(t, t0)
    assert torch.equal(target.mean, online.mean)


def test_ema_update_refuses_modules_of_other_shapes():
    with pytest.raises(ValueError, match="target parameters"):
        ema_update(nn.Linear(4, 3), nn.Sequential(nn.Linear(4, 3), nn.Linear(3, 3)), 0.9)


# ---------------------------------------------------------------- the optimizer


def test_a_loaded_optimizer_state_keeps_the_fused_kernel_and_its_moments():
    """A checkpoint written before the fused kernel holds AdamW's default flags; loading it must not
    switch the run back to the per-tensor loop, and the moments must arrive unchanged."""
    torch.manual_seed(0)
    params = [nn.Parameter(torch.randn(5, 3)), nn.Parameter(torch.randn(3))]
    cfg = TrainConfig()
    saved_by = torch.optim.AdamW(params, lr=cfg.lr, betas=cfg.betas, weight_decay=cfg.weight_decay)
    for p in params:
        p.grad = torch.randn_like(p)
    saved_by.step()
    state = saved_by.state_dict()
    assert state["param_groups"][0]["fused"] is None

    optimizer = build_optimizer(params, cfg)
    load_optimizer_state(optimizer, state)
    assert all(group["fused"] is True for group in optimizer.param_groups)
    for p in params:
        assert torch.equal(optimizer.state[p]["exp_avg"], saved_by.state[p]["exp_avg"])
    optimizer.step()  # the fused kernel accepts the loaded state
    assert int(optimizer.state[params[0]]["step"]) == 2


def test_fused_adamw_takes_the_default_update():
    torch.manual_seed(0)
    cfg = TrainConfig()
    plain = [nn.Parameter(torch.randn(6, 4))]
    fused = [nn.Parameter(plain[0].detach().clone())]
    start = plain[0].detach().clone()
    reference = torch.optim.AdamW(plain, lr=cfg.lr, betas=cfg.betas, weight_decay=cfg.weight_decay)
    optimizer = build_optimizer(fused, cfg)
    for _ in range(3):
        grad = torch.randn(6, 4)
        plain[0].grad, fused[0].grad = grad.clone(), grad.clone()
        reference.step()
        optimizer.step()
    assert torch.allclose(plain[0], fused[0], atol=1e-6)
    assert not torch.allclose(fused[0], start, atol=1e-5)  # the update moved them


# ---------------------------------------------------------------- the predictor's rollout


def test_a_rollout_conditions_each_step_on_its_own_action_forward_and_backward():
    """The rollout's per-step conditioning is split once per rollout; step j must still use action j:
    rolling out one action at a time gives the same predictions and the same action gradients."""
    torch.manual_seed(0)
    model = HJEPA(ModelConfig(preset="nano", obs_mode="state", state_dim=17))
    n, horizon = 5, 3
    z = torch.nn.functional.layer_norm(torch.randn(n, model.latent_dims[0]), (model.latent_dims[0],))
    subgoal = torch.randn(n, model.latent_dims[1])
    actions = torch.randn(n, horizon, model.action_dim, requires_grad=True)
    together = model.rollout(z, actions, subgoal)
    together.square().sum().backward()
    grad_together = actions.grad.clone()

    actions.grad = None
    z_j, steps = z, []
    for j in range(horizon):
        z_j = model.rollout(z_j, actions[:, j : j + 1], subgoal)[:, 0]
        steps.append(z_j)
    one_by_one = torch.stack(steps, dim=1)
    one_by_one.square().sum().backward()
    assert torch.allclose(together, one_by_one, atol=1e-5)
    assert torch.allclose(grad_together, actions.grad, atol=1e-5)
    assert not torch.allclose(together[:, 0], together[:, 1], atol=1e-3)  # the steps differ


# ---------------------------------------------------------------- state-mode resume


def state_spec(steps: int) -> TrainSpec:
    return TrainSpec(
        model=ModelConfig(preset="nano", obs_mode="state", state_dim=17),
        train=TrainConfig(steps=steps, batch_size=16, log_every=2, checkpoint_every=100, probe_states=0,
                          proposal=ProposalFitConfig(steps=0)),
        seed=5,
    )


def test_state_mode_training_is_deterministic_and_resumes_exactly(state_dataset, tmp_path):
    uninterrupted = read_checkpoint(train(state_spec(6), state_dataset, tmp_path / "whole"))
    again = read_checkpoint(train(state_spec(6), state_dataset, tmp_path / "again"))
    stopped = train(state_spec(6), state_dataset, tmp_path / "parts", stop_after=3)
    resumed = read_checkpoint(train(state_spec(6), state_dataset, tmp_path / "parts", resume_from=stopped))
    assert resumed["step"] == uninterrupted["step"] == 6
    for name, tensor in uninterrupted["model"].items():
        assert torch.equal(tensor, again["model"][name]), name
        assert torch.equal(tensor, resumed["model"][name]), name
    for a, b in zip(uninterrupted["optimizer"]["state"].values(), resumed["optimizer"]["state"].values()):
        assert torch.equal(a["exp_avg"], b["exp_avg"]) and torch.equal(a["exp_avg_sq"], b["exp_avg_sq"])
    assert resumed["optimizer"]["param_groups"][0]["fused"] is True


# ---------------------------------------------------------------- the benchmark


def test_state_mode_bench_reports_the_loop_its_bound_and_their_ratio():
    parser = argparse.ArgumentParser()
    train_bench.add_arguments(parser)
    args = parser.parse_args(["--obs-mode", "state", "--preset", "nano", "--trajectories", "2", "--steps", "2",
                              "--threads", "1"])
    result = train_bench.run(args)
    assert result["obs_mode"] == "state" and result["image_size"] is None
    assert result["batch_size"] == CPU_RECIPE_BATCH_SIZE  # the CPU recipe's batch, not Table VII's
    assert result["samples_per_s"] > 0 and result["bare_samples_per_s"] > 0
    assert result["ratio"] == pytest.approx(result["samples_per_s"] / result["bare_samples_per_s"])
    assert result["gflop_per_step"] > 0


def test_the_two_checkout_bench_drives_both_trainers_in_turns_and_refuses_a_non_checkout(tmp_path):
    parser = argparse.ArgumentParser()
    train_versions.add_arguments(parser)
    repo = str(train_versions.REPO)
    args = parser.parse_args(["--before", repo, "--trajectories", "4", "--rounds", "2", "--steps-per-round", "2",
                              "--warmup", "1"])
    result = train_versions.run(args)
    assert result["batch_size"] == CPU_RECIPE_BATCH_SIZE and "batch_size_before" not in result
    for side in train_versions.SIDES:
        assert result[f"{side}_step_ms"] > 0 and result[f"{side}_cpu_ms_per_step"] > 0
        assert result[f"{side}_samples_per_s"] == pytest.approx(
            CPU_RECIPE_BATCH_SIZE / result[f"{side}_step_ms"] * 1e3, rel=0.01)
    assert result["speedup"] > 0
    with pytest.raises(ValueError, match="--before"):
        train_versions.run(parser.parse_args(["--before", str(tmp_path), "--trajectories", "2"]))
