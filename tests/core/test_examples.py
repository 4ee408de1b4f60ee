"""The shipped files validate: every sweep in examples/ and every training recipe in examples/recipes/."""

from __future__ import annotations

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


def test_the_state_push_recipe_collects_the_scripted_expert_in_state_mode():
    from hjepa_core.configs.data import CollectSpec

    spec = CollectSpec.model_validate(yaml.safe_load((EXAMPLES / "recipes" / "push_state_collect.yaml").read_text()))
    assert (spec.env.task, spec.env.obs_mode, spec.trajectories) == ("push", "state", 1000)
    assert spec.policy_mix.fractions == {"scripted": 1.0}
