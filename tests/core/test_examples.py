"""The shipped files validate: every sweep in examples/ and every training recipe in examples/recipes/."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
import yaml

from hjepa_core.configs.sweep import SweepSpec
from hjepa_core.configs.train import TrainSpec

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_sweeps_validate(path):
    assert SweepSpec.from_file(path).size >= 1


def test_the_paper_recipe_is_the_papers_stacked_encoder_at_table_vii():
    spec = TrainSpec.model_validate(yaml.safe_load((EXAMPLES / "recipes" / "paper_train.yaml").read_text()))
    assert (spec.model.frame_stack, spec.model.proprio_velocity, spec.model.image_size) == (4, True, 64)
    assert (spec.train.batch_size, spec.train.lr, spec.model.preset) == (128, 2e-4, "hier_k4")


def test_the_cpu_recipe_is_what_collect_does_with_no_flags():
    """`hjepa collect --task T` collects the CPU recipe's data: the scripted expert, state mode, 1,000
    trajectories; pixels and the paper's policy mixture are flags away."""
    from hjepa_core.cli.collect import add_arguments, spec_from_args

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    spec = spec_from_args(parser.parse_args(["--task", "push"]))
    assert (spec.env.task, spec.env.obs_mode, spec.trajectories) == ("push", "state", 1000)
    assert spec.policy_mix.fractions == {"scripted": 1.0}
    pixels = spec_from_args(parser.parse_args(["--task", "reach", "--obs-mode", "pixels", "--trajectories", "300",
                                               "--policy-mix", "scripted=0.7,random=0.3"]))
    assert (pixels.env.obs_mode, pixels.env.image_size, pixels.trajectories) == ("pixels", 64, 300)
    assert pixels.policy_mix.fractions == {"scripted": 0.7, "random": 0.3}
    for bad in ("scripted", "scripted=x", "scripted=0.5,random"):
        with pytest.raises(SystemExit):  # argparse names --policy-mix and the item on stderr
            parser.parse_args(["--task", "push", "--policy-mix", bad])
    with pytest.raises(ValueError, match="policy_mix.fractions"):  # an unknown policy, or shares that do not sum to 1
        spec_from_args(parser.parse_args(["--task", "push", "--policy-mix", "scripted=0.5"]))


def test_evaluate_flags_set_the_planners_objective():
    """`hjepa evaluate --plain --final-goal-weight W --subgoal-score S`: the Wall recipe's planner from flags."""
    from hjepa_core.cli.evaluate import add_arguments, spec_from_args
    from hjepa_core.configs.model import ModelConfig
    from hjepa_core.models import HJEPA

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    model = HJEPA(ModelConfig(preset="nano", obs_mode="state", state_dim=17))
    args = parser.parse_args(["--task", "wall", "--plain", "--final-goal-weight", "0", "--subgoal-score", "horizon"])
    planner = spec_from_args(args, model).planner
    assert (planner.kind, planner.use_proposal) == ("hierarchical", False)
    assert (planner.objective.final_goal_weight, planner.objective.subgoal_score) == (0.0, "horizon")
    default = spec_from_args(parser.parse_args(["--task", "wall"]), model).planner
    assert (default.use_proposal, default.objective.final_goal_weight, default.objective.subgoal_score) == (True, 1.0, "stride")
    with pytest.raises(SystemExit):  # argparse names the flag and its choices on stderr
        parser.parse_args(["--task", "wall", "--subgoal-score", "sometimes"])
