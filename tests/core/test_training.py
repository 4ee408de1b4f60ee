"""Training: EMA (Eq. 8), diagnostics, collapse detection, checkpoints and exact resume, the train
stage on a small collected dataset, and the `hjepa models` / `hjepa train` commands."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from hjepa_core.configs.data import CollectSpec
from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.model import AblationConfig, ModelConfig
from hjepa_core.configs.train import CollapseConfig, ProposalFitConfig, TrainConfig, TrainSpec
from hjepa_core.data import TrajectoryDataset, WindowSampler, collect, open_dataset
from hjepa_core.logging import MemoryLogger
from hjepa_core.training import (
    CollapseDetector,
    check_dataset,
    compute_losses,
    dimension_std,
    ema_momentum,
    ema_update,
    is_collapsed,
    load_model,
    rankme,
    read_checkpoint,
    sensitivity,
    train,
)
from hjepa_core.models import HJEPA
from hjepa_core.training.proposal import fit_proposal

IMAGE = 32


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """The test machine's cores are shared: one intra-op thread is faster and steadier."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """A small Push dataset collected with the project's own collector (32x32 frames)."""
    out = tmp_path_factory.mktemp("data") / "push"
    spec = CollectSpec(env=EnvConfig(task="push", obs_mode="pixels", image_size=IMAGE, episode_steps=30), trajectories=12, shard_size=6)
    collect(spec, out)
    return out


def spec(steps: int, batch: int = 32, action_proposal: bool = False, **train_fields) -> TrainSpec:
    train_fields.setdefault("log_every", 10)
    return TrainSpec(
        model=ModelConfig(preset="nano", obs_mode="pixels", image_size=IMAGE, action_proposal=action_proposal),
        train=TrainConfig(steps=steps, batch_size=batch, **train_fields),
        seed=3,
    )


# ---------------------------------------------------------------- EMA (Eq. 8)


def test_ema_update_matches_its_formula():
    torch.manual_seed(0)
    online, target = nn.Linear(4, 3), nn.Linear(4, 3)
    before = [p.detach().clone() for p in target.parameters()]
    m = 0.9
    ema_update(target, online, m)
    for t, t0, o in zip(target.parameters(), before, online.parameters()):
        assert torch.allclose(t, m * t0 + (1 - m) * o)  # θ_target ← m θ_target + (1 − m) θ_online
    assert all(p.grad is None for p in target.parameters())


def test_ema_momentum_rises_linearly_from_start_to_end():
    values = [ema_momentum(s, 11, 0.996, 1.0) for s in range(11)]
    assert values[0] == 0.996 and values[-1] == pytest.approx(1.0)
    assert values[5] == pytest.approx(0.998)
    assert values == sorted(values)


# ---------------------------------------------------------------- diagnostics and collapse


def test_rankme_and_dimension_std():
    spread = torch.randn(512, 16, generator=torch.Generator().manual_seed(0))
    assert 14.0 < rankme(spread) <= 16.0
    rank_one = torch.randn(512, 1) @ torch.randn(1, 16)
    assert rankme(rank_one) < 1.1
    std_mean, std_min = dimension_std(spread * torch.linspace(0.5, 2.0, 16))
    assert std_min == pytest.approx(0.5, rel=0.15) and std_mean == pytest.approx(1.25, rel=0.1)


def test_sensitivity_measures_how_much_predictions_follow_an_input():
    goals = torch.randn(64, 8)
    assert sensitivity(lambda g: g, goals) == pytest.approx(1.0)
    assert sensitivity(lambda g: 0.5 * g + 3.0, goals) == pytest.approx(0.5)
    assert sensitivity(lambda g: torch.zeros_like(g), goals) == 0.0


def layer_normalised(z: torch.Tensor) -> torch.Tensor:
    return nn.functional.layer_norm(z, z.shape[-1:])


def test_collapse_detector_fires_on_collapsed_embeddings_and_not_on_healthy_ones():
    cfg = CollapseConfig(warmup_steps=10, patience=3)
    g = torch.Generator().manual_seed(0)
    healthy = layer_normalised(torch.randn(256, 32, generator=g))
    collapsed = layer_normalised(torch.randn(1, 32, generator=g) + 1e-3 * torch.randn(256, 32, generator=g))
    assert not is_collapsed(dimension_std(healthy)[0], rankme(healthy), cfg)
    assert is_collapsed(dimension_std(collapsed)[0], rankme(collapsed), cfg)

    detector = CollapseDetector(cfg)
    for step in range(0, 100, 10):
        assert not detector.check(step, healthy)
    assert not detector.check(0, collapsed)  # warm-up: no verdict yet
    detector = CollapseDetector(cfg)
    flags = [detector.check(step, collapsed) for step in (10, 20, 30, 40)]
    assert flags == [False, False, True, True] and detector.collapsed_at == 30
    assert detector.should_stop

    restored = CollapseDetector(cfg)
    restored.load_state_dict(detector.state_dict())
    assert restored.collapsed_at == 30


def test_a_healthy_check_resets_the_collapse_streak():
    cfg = CollapseConfig(warmup_steps=0, patience=2)
    detector = CollapseDetector(cfg)
    assert [detector.update(s, std, 10.0) for s, std in enumerate([0.0, 0.5, 0.0, 0.0])] == [False, False, False, True]


# ---------------------------------------------------------------- the train stage


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory) -> tuple[Path, MemoryLogger, TrainSpec]:
    run_spec = spec(steps=100, checkpoint_every=50, action_proposal=True)
    logger = MemoryLogger()
    out = tmp_path_factory.mktemp("run")
    return train(run_spec, dataset, out, logger=logger), logger, run_spec


def test_short_training_lowers_prediction_loss_without_collapse(trained):
    checkpoint, logger, run_spec = trained
    records = [(s, m) for s, m in logger.records if "loss" in m]  # the training steps' metrics
    steps = [s for s, _ in records]
    assert steps[0] == 0 and steps == list(range(0, 100, 10))  # logged from step 0
    first = records[0][1]
    for key in ("pred_l1", "pred_l1_rollout", "pred_l2", "var", "cov", "std_mean_l1", "std_min_l1",
                "rankme_l1", "std_mean_l2", "rankme_l2", "goal_sensitivity", "action_sensitivity"):
        assert key in first

    prediction = [m["pred_l1"] + m["pred_l1_rollout"] for _, m in records]
    assert sum(prediction[-3:]) / 3 < 0.6 * sum(prediction[:2]) / 2
    limits = run_spec.train.collapse
    for _, m in records:
        assert m["std_mean_l1"] > 2 * limits.min_std and m["rankme_l1"] > 2 * limits.min_rankme
        assert m["collapsed"] == 0.0
    assert records[-1][1]["std_mean_l1"] > first["std_mean_l1"]  # the variance term spreads the latents

    assert checkpoint.name == "final.pt"
    assert sorted(p.name for p in checkpoint.parent.iterdir()) == ["ckpt-0000050.pt", "ckpt-0000100.pt", "final.pt"]


def test_every_checkpoint_logs_the_energy_probe_by_step(trained):
    checkpoint, logger, run_spec = trained
    probes = [(s, m) for s, m in logger.records if "probe_rank_corr_flat" in m]
    # checkpoint_every=50 over 100 steps, and the final model again once its action proposal is fitted
    assert [s for s, _ in probes] == [50, 100, 100]
    for _, figures in probes:
        assert {"probe_best_improves_flat", "probe_rank_corr_hierarchical", "probe_subgoal_toward_goal_hierarchical",
                "probe_l2_rank_corr_hierarchical", "probe_l2_plan_misjudged_hierarchical"} <= set(figures)
        assert not [name for name in figures if name.startswith("probe_l2_") and name.endswith("_flat")]  # level 2's, once
        assert all(-1.0 <= v <= 1.0 for k, v in figures.items() if "corr" in k)
    assert read_checkpoint(checkpoint)["metrics"]["probe_rank_corr_flat"] == probes[-1][1]["probe_rank_corr_flat"]


def test_load_model_gives_an_eval_model_with_its_dataset_metadata(trained, dataset):
    model = load_model(trained[0])
    assert isinstance(model, HJEPA) and not model.training
    assert model.task == "push"
    assert {k: model.metadata[k] for k in ("task", "action_dim", "image_size", "obs_mode", "step", "collapsed")} == {
        "task": "push", "action_dim": 4, "image_size": IMAGE, "obs_mode": "pixels", "step": 100, "collapsed": False,
    }
    assert model.config == trained[2].model
    # proprio is standardised with the training data's statistics, saved with the weights
    proprio = torch.from_numpy(open_dataset(dataset).observations["proprio"]).flatten(0, -2)
    assert torch.allclose(model.encoder.proprio_mean, proprio.mean(0), atol=1e-5)
    assert torch.equal(model.encoder.proprio_std, model.target_encoder.proprio_std)
    payload = read_checkpoint(trained[0])
    assert torch.equal(model.state_dict()["encoder.head.0.0.weight"], payload["model"]["encoder.head.0.0.weight"])


def test_resume_is_exact(dataset, tmp_path):
    run_spec = spec(steps=6, batch=8, log_every=1, checkpoint_every=100)
    whole = MemoryLogger()
    uninterrupted = read_checkpoint(train(run_spec, dataset, tmp_path / "whole", logger=whole))

    first, second = MemoryLogger(), MemoryLogger()
    stopped = train(run_spec, dataset, tmp_path / "parts", logger=first, stop_after=3)
    assert stopped.name == "ckpt-0000003.pt" and read_checkpoint(stopped)["step"] == 3
    resumed = read_checkpoint(train(run_spec, dataset, tmp_path / "parts", resume_from=stopped, logger=second))

    assert resumed["step"] == uninterrupted["step"] == 6
    assert resumed["model"].keys() == uninterrupted["model"].keys()
    for name, tensor in uninterrupted["model"].items():
        assert torch.equal(tensor, resumed["model"][name]), name
    for a, b in zip(uninterrupted["optimizer"]["state"].values(), resumed["optimizer"]["state"].values()):
        assert all(torch.equal(a[k], b[k]) for k in a)
    assert first.records + second.records == whole.records


def test_resume_refuses_another_spec(dataset, tmp_path):
    stopped = train(spec(steps=4, batch=8), dataset, tmp_path, stop_after=1)
    with pytest.raises(ValueError, match="resume_from"):
        train(spec(steps=4, batch=8, lr=1e-3), dataset, tmp_path, resume_from=stopped)


@pytest.mark.parametrize(
    ("model", "named"),
    [
        ({"image_size": 64}, "image_size"),
        ({"action_dim": 3}, "action_dim"),
        ({"obs_mode": "state"}, "obs_mode"),
    ],
)
def test_a_dataset_that_does_not_fit_the_model_fails_before_training(dataset, tmp_path, model, named):
    bad = TrainSpec(model=ModelConfig(preset="nano", **{"obs_mode": "pixels", "image_size": IMAGE, **model}), train=TrainConfig(steps=2))
    with pytest.raises(ValueError, match=named):
        train(bad, dataset, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_collapse_detector_stops_a_run_early(dataset, tmp_path):
    never_healthy = CollapseConfig(min_std=100.0, warmup_steps=0, patience=2)
    logger = MemoryLogger()
    checkpoint = train(spec(steps=50, batch=8, log_every=1, collapse=never_healthy), dataset, tmp_path, logger=logger)
    payload = read_checkpoint(checkpoint)
    assert checkpoint.name == "final.pt" and payload["step"] == 2 and payload["collapsed"] is True
    assert [m["collapsed"] for _, m in logger.records if "loss" in m] == [0.0, 1.0]


def test_no_var_reg_drops_exactly_the_variance_term(dataset):
    data = open_dataset(dataset)
    cfg = TrainConfig(batch_size=16)
    batch = WindowSampler(data, frame_stack=1, horizon=4, goal_min_offset=4, seed=0).sample(16)
    losses = {}
    for flag in (False, True):
        torch.manual_seed(0)
        model = HJEPA(ModelConfig(preset="nano", obs_mode="pixels", image_size=IMAGE), AblationConfig(no_var_reg=flag))
        torch.manual_seed(1)
        losses[flag] = compute_losses(model, batch, cfg)
    assert losses[True].terms["var"] == losses[False].terms["var"] > 0
    expected = losses[False].loss - cfg.lambda_var * losses[False].terms["var"]
    assert losses[True].loss.item() == pytest.approx(expected.item(), rel=1e-6)


def synthetic_state_dataset(trajectories: int = 6, steps: int = 24, state_dim: int = 13) -> TrajectoryDataset:
    g = np.random.default_rng(0)
    observations = {
        "state": g.normal(size=(trajectories, steps + 1, state_dim)).astype(np.float32),
        "proprio": g.normal(size=(trajectories, steps + 1, 7)).astype(np.float32),
    }
    return TrajectoryDataset(observations, g.uniform(-1, 1, size=(trajectories, steps, 4)).astype(np.float32))


@pytest.mark.parametrize(
    ("model", "ablations"),
    [
        ({"levels": 1}, {}),
        ({"levels": 3, "goal_fusion": "concat"}, {}),
        ({}, {"shared_predictor": True}),
        ({}, {"no_goal_token": True, "no_horizon_embedding": True}),
        ({"obs_mode": "state", "latent_tokens": 2}, {}),
        ({"inverse_dynamics": False}, {"no_level2": True}),
    ],
)
def test_every_configuration_trains_all_its_online_parameters(dataset, model, ablations):
    run_spec = TrainSpec(
        model=ModelConfig(**{"preset": "nano", "obs_mode": "pixels", "image_size": IMAGE, **model}),
        ablations=AblationConfig(**ablations),
        train=TrainConfig(batch_size=16, goal_dropout=0.5, teacher_forcing_steps=2),
    )
    data = synthetic_state_dataset() if model.get("obs_mode") == "state" else open_dataset(dataset)
    config = check_dataset(run_spec.model, data)
    net = HJEPA(config, run_spec.ablations)
    horizon = run_spec.window_horizon(data.episode_steps)
    sampler = WindowSampler(data, config.frame_stack, horizon, run_spec.goal_min_offset, seed=0)
    losses = compute_losses(net, sampler.sample(16), run_spec.train)
    assert torch.isfinite(losses.loss)
    assert set(losses.latents) == set(range(1, net.levels + 1))
    expected = {"pred_l1", "pred_l1_rollout", *(f"pred_l{lv}" for lv in range(2, net.levels + 1)), "var", "cov", "loss"}
    expected |= {"idm"} if config.inverse_dynamics else set()
    assert set(losses.terms) == expected | ({"pred_l2_macro"} if net.has_macro_actions else set())
    losses.loss.backward()
    silent = [name for name, p in net.named_parameters() if p.requires_grad and (p.grad is None or not p.grad.any())]
    assert silent == []
    assert all(p.grad is None for p in net.target_encoder.parameters())


# ---------------------------------------------------------------- commands


def test_hjepa_models_lists_every_preset_as_json(capsys):
    from hjepa_core.configs.experiment import ExperimentSpec
    from hjepa_core.envs.tabletop import STATE_DIM
    from hjepa_core.models import parameter_count
    from service.cli import main

    assert main(["models", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    by_name = {r["name"]: r for r in rows}
    assert set(by_name) == {"nano", "micro", "mini", "tiny", "small", "base", "hier_k4", "hier_k8"}
    assert by_name["hier_k8"]["levels"] == 2 and by_name["hier_k8"]["K"] == 8 and by_name["tiny"]["K"] is None
    assert all(isinstance(r["params"], int) and r["params"] > 0 for r in rows)
    # P of the default run's model: the default experiment observes state, and so does a bare ModelConfig
    assert {r["input"] for r in rows} == {f"{STATE_DIM}-d state"}
    default_model = ExperimentSpec(task="push", env={"task": "push"}).model
    assert by_name["micro"]["params"] == parameter_count(default_model.model_copy(update={"state_dim": STATE_DIM}))


def test_hjepa_models_says_which_input_p_was_counted_for(capsys):
    from hjepa_core.configs.model import ModelConfig
    from hjepa_core.envs.tabletop import STATE_DIM
    from hjepa_core.models import parameter_count
    from service.cli import main

    assert main(["models", "--obs-mode", "state"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"P: trainable parameters at {STATE_DIM}-d state input"
    rows = {r["name"]: r for r in json.loads(out[-1])}
    state_micro = parameter_count(ModelConfig(preset="micro", obs_mode="state", state_dim=STATE_DIM))

    assert main(["models", "--obs-mode", "pixels"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "P: trainable parameters at 64x64 pixels input"
    pixels = {r["name"]: r for r in json.loads(out[-1])}
    assert rows["micro"]["params"] == state_micro < pixels["micro"]["params"]
    assert pixels["micro"]["params"] == parameter_count(ModelConfig(preset="micro", obs_mode="pixels"))

    assert main(["models", "--image-size", "32", "--json"]) == 0  # a frame side asks for pixels
    small = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert small["micro"]["params"] == parameter_count(ModelConfig(preset="micro", obs_mode="pixels", image_size=32))
    assert main(["models", "--image-size", "30"]) == 2  # no conv stack halves 30 three times
    assert "--image-size 30: image_size: 30 is not divisible" in capsys.readouterr().err


def test_hjepa_train_takes_shapes_from_the_dataset_and_writes_checkpoints(dataset, tmp_path, capsys):
    from service.cli import main

    out = tmp_path / "cli"
    assert main(["train", "--dataset", str(dataset), "--out", str(out), "--preset", "nano", "--steps", "3",
                 "--batch-size", "8", "--log-every", "1", "--quiet"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["step"] == 3 and Path(result["checkpoint"]) == out / "final.pt"
    assert load_model(out / "final.pt").image_size == IMAGE
    lines = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    # 3 steps, then the final probe (a pixel model fits no action proposal by default)
    assert len(lines) == 4 and "probe_rank_corr_flat" in lines[-1]["metrics"]
    assert load_model(out / "final.pt").action_proposal is None

    assert main(["train", "--dataset", str(dataset), "--out", str(tmp_path / "bad"), "--preset", "nano",
                 "--stride", "1"]) == 2
    assert "stride" in capsys.readouterr().err


@pytest.mark.slow
def test_a_trained_model_uses_its_actions(tmp_path):
    """Rollouts with the true actions predict held-out futures better than with shuffled actions (a
    model that ignores its actions leaves a planner nothing to choose between)."""
    env = EnvConfig(task="push", obs_mode="pixels", image_size=IMAGE)
    collect(CollectSpec(env=env, trajectories=64, shard_size=32), tmp_path / "train")
    collect(CollectSpec(env=env, trajectories=16, shard_size=16, data_seed=5), tmp_path / "held_out")
    run_spec = TrainSpec(model=ModelConfig(preset="nano", obs_mode="pixels", image_size=IMAGE), train=TrainConfig(steps=800))
    model = load_model(train(run_spec, tmp_path / "train", tmp_path / "run"))

    k = model.frame_stack
    batch = WindowSampler(open_dataset(tmp_path / "held_out"), k, 8, 4, seed=0).sample(256)
    with torch.no_grad():
        z = model.encode({"pixels": batch["pixels"][:, :k], "proprio": batch["proprio"][:, :k]})
        last = {"pixels": batch["pixels"][:, 8 : 8 + k], "proprio": batch["proprio"][:, 8 : 8 + k]}  # at t+8
        target = model.encode_goal(last)
        goal = model.lift(model.encode_goal({"pixels": batch["goal_pixels"], "proprio": batch["goal_proprio"]}), 2)
        actions = batch["actions"][:, k - 1 : k - 1 + 8]
        shuffled = actions[torch.randperm(256, generator=torch.Generator().manual_seed(0))]
        true_error = (model.rollout(z, actions, goal)[:, -1] - target).abs().mean()
        shuffled_error = (model.rollout(z, shuffled, goal)[:, -1] - target).abs().mean()
    assert true_error < 0.95 * shuffled_error


def test_the_proposal_planner_acts_a_real_fitted_proposal_in_closed_loop(trained):
    """planner.kind='proposal' on the real final checkpoint: every action is the fitted policy's own output at
    the episode's encoded latent toward the lifted goal, and a periodic checkpoint (no proposal) is refused."""
    from hjepa_core.configs.planner import PlannerConfig
    from hjepa_core.configs.seeds import trajectory_seed
    from hjepa_core.envs import make_env
    from hjepa_core.evaluation.episode import run_episode
    from hjepa_core.planning import ObservationStack, make_planner

    final, _, _ = trained
    model = load_model(final)
    assert model.frame_stack == 1  # so each observation alone is the planner's history
    env = make_env(EnvConfig(task="push", obs_mode="pixels", image_size=IMAGE, episode_steps=5))
    log = run_episode(env, make_planner(PlannerConfig(kind="proposal"), model), seed=trajectory_seed(7, 0), record=True)
    goal = model.lift(model.encode_goal(ObservationStack.repeat(log.goal, model.frame_stack).batch()), 2, target=True)
    with torch.no_grad():
        for obs, action in zip(log.observations, log.actions):
            expected = model.propose_action(model.encode(ObservationStack.repeat(obs, model.frame_stack).batch()), goal)
            assert np.allclose(action, expected[0].numpy(), atol=1e-6)
    with pytest.raises(ValueError, match="planner.kind='proposal'.*periodic checkpoint"):
        make_planner(PlannerConfig(kind="proposal"), load_model(final.parent / "ckpt-0000050.pt"))
    # an evaluation of it runs no energy-landscape probe: it scores no energy (the flat planner's run does)
    from hjepa_core.configs.evaluation import EvalConfig, EvalSpec, ProbeConfig
    from hjepa_core.evaluation.evaluate import evaluate_model

    evaluation = EvalConfig(episodes=1, media_episodes=0, diversity_goals=0, prediction_windows=0,
                            probe=ProbeConfig(states=2))
    results = {kind: evaluate_model(EvalSpec(env=EnvConfig(task="push", obs_mode="pixels", image_size=IMAGE, episode_steps=5),
                                             planner=PlannerConfig(kind=kind), evaluation=evaluation), model)
               for kind in ("proposal", "flat")}
    assert results["proposal"]["planner"] == "proposal"
    assert not [k for k in results["proposal"] if k.startswith("probe_")]
    assert "probe_rank_corr" in results["flat"]


def test_the_final_checkpoint_carries_a_fitted_action_proposal_and_the_periodic_ones_none(trained):
    final, logger, run_spec = trained
    assert run_spec.model.action_proposal
    model = load_model(final)
    assert model.action_proposal is not None
    periodic = load_model(final.parent / "ckpt-0000050.pt")
    assert periodic.action_proposal is None  # fitted after the last step only
    assert [step for step, _ in logger.series("proposal_loss")] == [run_spec.train.steps]
    assert "proposal_loss" in read_checkpoint(final)["metrics"]


def test_fitting_the_proposal_leaves_the_world_model_untouched_and_learns_the_actions(dataset):
    """Hindsight cloning on frozen latents: the world model's weights are bit-identical afterwards, and the
    fitted proposal's error ends below that of proposing the data's mean action (which an untrained tanh head
    does not reach; this data's random-policy trajectories keep any proposal far from exact)."""
    data = open_dataset(dataset)
    config = check_dataset(ModelConfig(preset="nano", obs_mode="pixels", image_size=IMAGE), data)
    torch.manual_seed(0)
    net = HJEPA(config)
    before = {name: t.clone() for name, t in net.state_dict().items()}
    net.attach_proposal()
    figures = fit_proposal(net, data, ProposalFitConfig(steps=400, batch_size=128), seed=0, steps=400)
    after = net.state_dict()
    assert all(torch.equal(before[name], after[name]) for name in before)
    assert figures["proposal_loss"] < 0.95 * figures["proposal_loss_mean_action"]
    net.attach_proposal()
    short = fit_proposal(net, data, ProposalFitConfig(steps=400, batch_size=128), seed=0, steps=5)
    assert short["proposal_loss"] > figures["proposal_loss"]  # the fit runs the steps it is given


def test_a_model_built_without_the_proposal_trains_without_one(dataset, tmp_path):
    assert load_model(train(spec(steps=4, batch=8), dataset, tmp_path)).action_proposal is None


def test_the_proposal_is_on_by_default_for_state_observations_only():
    assert ModelConfig(obs_mode="state").action_proposal and not ModelConfig(obs_mode="pixels").action_proposal
    assert ModelConfig(obs_mode="pixels", action_proposal=True).action_proposal  # asked for, it is built
    assert not ModelConfig(obs_mode="state", action_proposal=False).action_proposal
