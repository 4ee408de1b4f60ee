"""`--help` speaks to the user: each flag that sets a config field says what the field means, its
default and its place in a YAML spec, read from the config itself (so help and configs cannot drift)."""

from __future__ import annotations

from hjepa_core.cli.flags import field_help
from hjepa_core.configs.data import DataConfig
from hjepa_core.configs.model import AblationConfig
from hjepa_core.configs.train import TrainConfig
from service.cli import build_parser


def test_field_help_reads_the_description_the_default_and_the_spec_path():
    steps = TrainConfig.model_fields["steps"]
    assert field_help(TrainConfig, "steps", "train.steps") == f"{steps.description} (default {steps.default}; spec: train.steps)"
    assert field_help(AblationConfig, "no_level2") == AblationConfig.model_fields["no_level2"].description  # no 'False'
    assert field_help(DataConfig, "trajectories").startswith("trajectories (default ")


def test_science_commands_help_names_no_code():
    for command in ("collect", "train"):
        text = build_parser(command)._subparsers._group_actions[0].choices[command].format_help()
        assert "DataConfig." not in text and "sets " not in text, command
        assert "spec: " in text
