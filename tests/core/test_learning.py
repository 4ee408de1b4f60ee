"""A learning regression test: the state-mode Reach recipe learns to plan (not a timed assertion).

State observations take pixels out of the question, so this checks the rest of the learner: the
per-frame latent without velocity (`ModelConfig.proprio_velocity`), the losses, and the planners'
energy. The planners run plain CEM (no action proposal), so a cloned policy cannot carry the result: at this
small recipe the proposal alone is weaker than the planners, and as CEM's prior it holds the hierarchical
planner back (docs/results.md#learning-test-plain-cem). Before the latent compared like with like it planned to 10 % here (docs/results.md#motion-in-the-latent).
Slow: it collects, trains and evaluates a model."""

from __future__ import annotations

import pytest
import torch

from hjepa_core.configs.data import CollectSpec
from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.evaluation import EvalConfig, EvalSpec
from hjepa_core.configs.model import ModelConfig
from hjepa_core.configs.planner import PlannerConfig
from hjepa_core.configs.train import TrainConfig, TrainSpec
from hjepa_core.data import collect
from hjepa_core.evaluation.evaluate import evaluate
from hjepa_core.training import train

REACH = EnvConfig(task="reach", obs_mode="state")


@pytest.mark.slow
def test_the_state_mode_reach_recipe_plans_to_the_target(tmp_path):
    torch.set_num_threads(1)
    collect(CollectSpec(env=REACH, trajectories=300), tmp_path / "data")
    spec = TrainSpec(model=ModelConfig(obs_mode="state", state_dim=17), train=TrainConfig(steps=1500, probe_states=0))
    checkpoint = train(spec, tmp_path / "data", tmp_path / "run")
    for kind in ("flat", "hierarchical"):
        result = evaluate(
            EvalSpec(env=REACH, planner=PlannerConfig(kind=kind, device="cpu", use_proposal=False),
                     evaluation=EvalConfig(episodes=20, media_episodes=0, prediction_windows=0)),
            checkpoint,
        )
        assert result["reads_state"] == 0.0
        assert result["success_rate"] >= 0.8, (kind, result["success_rate"], result["probe_rank_corr"])
        assert result["probe_rank_corr"] > 0.4


WALL = EnvConfig(task="wall", obs_mode="state")


@pytest.mark.slow
def test_hierarchy_plans_around_the_wall_where_flat_planning_cannot(tmp_path):
    """The paper's plain CEM on the world model's energy, no action proposal: level 1 alone heads for the target
    and meets the wall; with level 2's sub-goal the same model goes through the door."""
    torch.set_num_threads(1)
    collect(CollectSpec(env=WALL, trajectories=1000), tmp_path / "data")
    spec = TrainSpec(model=ModelConfig(obs_mode="state", state_dim=17, action_proposal=False),
                     train=TrainConfig(steps=3000, probe_states=0))
    checkpoint = train(spec, tmp_path / "data", tmp_path / "run")
    success = {}
    for kind in ("flat", "hierarchical"):
        planner = PlannerConfig(kind=kind, device="cpu", objective={"final_goal_weight": 0.0})
        result = evaluate(EvalSpec(env=WALL, planner=planner, split="validation",
                                   evaluation=EvalConfig(episodes=10, media_episodes=0, prediction_windows=0,
                                                         diversity_goals=0)), checkpoint)
        success[kind] = result["success_rate"]
    assert success["flat"] <= 0.3 and success["hierarchical"] >= success["flat"] + 0.3, success
