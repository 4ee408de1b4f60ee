"""ExperimentSpec / SweepSpec (hjepa_core.configs.experiment, .sweep, .stages): composition, stage keys, grids."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from hjepa_core.configs.documents import SpecError, parse_document
from hjepa_core.configs.experiment import ExperimentSpec
from hjepa_core.configs.seeds import MAX_RUN_SEED
from hjepa_core.configs.sweep import SweepSpec


def keys(spec: ExperimentSpec, seed: int = 0) -> dict[str, str]:
    return {s.stage: s.key for s in spec.stage_specs(seed)}


def test_shared_fields_follow_their_source_and_conflicts_name_the_field():
    spec = ExperimentSpec(task="push", data={"image_size": 32, "obs_mode": "pixels", "episode_steps": 50})
    assert (spec.env.task, spec.env.image_size, spec.env.episode_steps, spec.model.image_size) == ("push", 32, 50, 32)
    assert ExperimentSpec.model_validate(spec.model_dump(mode="json")) == spec  # stored specs round-trip
    with pytest.raises(ValidationError, match=r"env\.image_size follows data\.image_size"):
        ExperimentSpec(task="reach", data={"image_size": 32}, env={"image_size": 64})
    with pytest.raises(ValidationError, match=r"env\.task follows task"):
        ExperimentSpec(task="reach", env={"task": "push"})


def test_unknown_fields_and_bad_values_are_refused_with_their_location():
    with pytest.raises(ValidationError) as info:
        ExperimentSpec(task="reach", model={"preset": "micro", "widht": 3})
    assert ("model", "widht") in [e["loc"] for e in info.value.errors()]
    with pytest.raises(ValidationError) as info:
        ExperimentSpec(task="fly")
    assert info.value.errors()[0]["loc"] == ("task",)
    with pytest.raises(ValidationError) as info:
        ExperimentSpec(task="reach", data={"trajectories": 10**12})
    assert info.value.errors()[0]["loc"] == ("data", "trajectories")


def test_stage_keys_share_identical_work():
    base = ExperimentSpec(task="reach")
    half = ExperimentSpec(task="reach", data={"fraction": 0.5})
    other_planner = ExperimentSpec(task="reach", planner={"kind": "flat"})
    # a data fraction is a prefix of one collection: same dataset, another model
    assert keys(base)["collect"] == keys(half)["collect"] and keys(base)["train"] != keys(half)["train"]
    # another planner evaluates the same trained model
    assert keys(base)["train"] == keys(other_planner)["train"]
    assert keys(base)["evaluate"] != keys(other_planner)["evaluate"]
    # the seed trains another model on the same data
    assert keys(base, 0)["collect"] == keys(base, 1)["collect"] and keys(base, 0)["train"] != keys(base, 1)["train"]
    stages = base.stage_specs(3)
    assert [s.depends_on for s in stages] == [[], [stages[0].key], [stages[1].key]]
    assert stages[1].payload["seed"] == 3 and stages[2].payload["seed"] == 3
    assert stages[1].resources.num_cpus == 2


def test_one_world_model_for_both_tasks_shares_its_collection_and_training():
    """Paper §VII-D: a Reach and a Push experiment over one mixed collection train one model."""
    mixed = {"tasks": ["reach", "push"], "obs_mode": "state"}
    reach, push = keys(ExperimentSpec(task="reach", data=mixed)), keys(ExperimentSpec(task="push", data=mixed))
    assert reach["collect"] == push["collect"] and reach["train"] == push["train"]
    assert reach["evaluate"] != push["evaluate"]
    assert keys(ExperimentSpec(task="push", data={"obs_mode": "state"}))["collect"] != push["collect"]
    with pytest.raises(ValidationError) as info:
        ExperimentSpec(task="push", data={"tasks": ["push"]})
    assert info.value.errors()[0]["loc"] == ("data", "tasks")


def test_a_baseline_planner_needs_no_data_or_training():
    stages = ExperimentSpec(task="reach", planner={"kind": "mpc"}).stage_specs(0)
    assert [(s.stage, s.depends_on) for s in stages] == [("evaluate", [])]


def test_run_seeds_are_checked():
    with pytest.raises(SpecError, match="seed") as info:
        ExperimentSpec(task="reach").stage_specs(-1)
    assert info.value.loc == ("seeds", 0)


SWEEP = """
name: size-sweep
base:
  task: reach
  model: {preset: micro}
grid:
  model.preset: [nano, mini]
  data.fraction: [0.5, 1.0]
seeds: [0, 1]
"""


def test_sweep_expands_grid_times_seeds_applying_the_grid_to_the_spec_as_written():
    sweep = SweepSpec.from_text(SWEEP)
    assert sweep.size == 8
    runs = sweep.expand()
    assert len(runs) == 8
    assert [(s.model.preset, s.data.fraction, seed) for s, seed in runs[:3]] == [
        ("nano", 0.5, 0), ("nano", 0.5, 1), ("nano", 1.0, 0)]
    nano, mini = runs[0][0].model, runs[-1][0].model
    assert nano.latent_dims != mini.latent_dims  # the preset's sizes follow the preset
    assert SweepSpec.from_text(sweep.model_dump_json(), "json").expand() == runs  # JSON too


def test_grid_over_levels_and_ablation_flags():
    sweep = SweepSpec(name="s", base={"task": "reach"},
                      grid={"model.levels": [1, 2], "ablations.no_var_reg": [False, True]})
    specs = [s for s, _ in sweep.expand()]  # the planner, left unset, follows each cell's model
    assert [(s.model.levels, len(s.model.latent_dims), s.ablations.no_var_reg, s.planner.kind) for s in specs] == [
        (1, 1, False, "flat"), (1, 1, True, "flat"), (2, 2, False, "hierarchical"), (2, 2, True, "hierarchical")]


def test_grid_over_a_shared_field_moves_everything_that_follows_it():
    sweep = SweepSpec(name="s", base={"task": "reach"}, grid={"data.image_size": [32, 64], "task": ["reach", "push"]})
    specs = [s for s, _ in sweep.expand()]
    assert [(s.env.image_size, s.model.image_size, s.env.task) for s in specs] == [
        (32, 32, "reach"), (32, 32, "push"), (64, 64, "reach"), (64, 64, "push")]
    push = specs[1].collect_spec()
    assert (push.env.task, push.env.image_size) == ("push", 32)


@pytest.mark.parametrize(("grid", "message"), [
    ({"model.K": [4, 8]}, r"model\.K: unknown field path: model has no field 'K'"),
    ({"model.stride.x": [4]}, r"model\.stride is a value"),
    ({"data.fraction": [0.5, 2.0]}, r"data\.fraction\[1\] = 2\.0: data\.fraction"),
    ({"model.preset": ["huge"]}, r"model\.preset\[0\]"),
    ({"data.fraction": []}, r"needs 1 to"),
    ({"data.fraction": [0.5, 0.5]}, r"distinct"),
])
def test_bad_grid_paths_and_values_name_the_field(grid, message):
    with pytest.raises(ValidationError, match=message) as info:
        SweepSpec(name="s", base={"task": "reach"}, grid=grid)
    assert info.value.errors()[0]["loc"] == ("grid",)


def test_a_cell_invalid_only_in_combination_names_the_cell():
    sweep = SweepSpec(name="s", base={"task": "reach", "model": {"preset": "micro"}},
                      grid={"model.levels": [1, 2], "model.latent_dims": [[64, 32]]})
    with pytest.raises(SpecError, match=r"cell \(model\.levels=1, model\.latent_dims=\[64, 32\]\)") as info:
        sweep.expand()
    assert info.value.loc == ("grid",)


@pytest.mark.parametrize(("seeds", "loc"), [([-1], ("seeds", 0)), ([0, MAX_RUN_SEED + 1], ("seeds", 1)),
                                            (["1"], ("seeds", 0)), ([], ("seeds",)), ([1, 1], ("seeds",))])
def test_bad_seeds_name_the_seed(seeds, loc):
    with pytest.raises(ValidationError) as info:
        SweepSpec(name="s", base={"task": "reach"}, seeds=seeds)
    assert info.value.errors()[0]["loc"] == loc


@pytest.mark.parametrize(("text", "fmt", "message"), [
    ("name: [unclosed", "yaml", "malformed YAML at line 1"),
    ('{"name": "x",', "json", "malformed JSON at line 1"),
    ("base: &b {task: reach}\nother: *b", "yaml", "aliases"),
    ('{"name": NaN}', "json", "NaN is not a JSON number"),
    ("name: .inf", "yaml", "not a finite number"),
    ("- a list", "yaml", "expected a mapping"),
    (b"\xff\xfe", None, "not UTF-8"),
])
def test_malformed_documents_are_refused(text, fmt, message):
    with pytest.raises(SpecError, match=message) as info:
        parse_document(text, fmt)
    assert info.value.loc[0] == "body"


@pytest.mark.parametrize(("base", "built"), [
    ({"model": {"levels": 1}}, "model.levels is 1"),
    ({"ablations": {"no_level2": True}}, "ablations.no_level2 builds level 1 only"),
])
def test_a_hierarchical_planner_on_a_one_level_model_is_refused_at_submission(base, built):
    with pytest.raises(ValidationError, match=rf"planner\.kind='hierarchical'.*{built}.*planner\.kind='flat'"):
        ExperimentSpec.model_validate({"task": "push", "planner": {"kind": "hierarchical"}, **base})
    ExperimentSpec.model_validate({"task": "push", "planner": {"kind": "flat"}, **base})  # flat plans it
    unset = ExperimentSpec.model_validate({"task": "push", "planner": {"device": "cpu"}, **base})
    assert unset.planner.kind == "flat" and ExperimentSpec.model_validate(unset.model_dump(mode="json")) == unset


def test_the_proposal_planner_needs_a_model_that_fits_a_proposal():
    """planner.kind='proposal' acts the action proposal alone: a learned run (collect, train, evaluate) in
    state mode, where the proposal is fitted by default; refused, naming the field, where it is not."""
    spec = ExperimentSpec.model_validate({"task": "push", "planner": {"kind": "proposal"}})
    assert spec.learned and spec.model.action_proposal
    assert [s.stage for s in spec.stage_specs(0)] == ["collect", "train", "evaluate"]
    with pytest.raises(ValidationError, match=r"planner\.kind='proposal'.*model\.action_proposal"):
        ExperimentSpec.model_validate({"task": "push", "planner": {"kind": "proposal"}, "data": {"obs_mode": "pixels"}})
    with pytest.raises(ValidationError, match=r"planner\.kind='proposal'.*model\.action_proposal"):
        ExperimentSpec.model_validate({"task": "push", "planner": {"kind": "proposal"},
                                       "model": {"action_proposal": False}})
    with pytest.raises(ValidationError, match=r"planner\.kind='proposal'.*train\.proposal\.steps"):
        ExperimentSpec.model_validate({"task": "push", "planner": {"kind": "proposal"},
                                       "train": {"proposal": {"steps": 0}}})


def test_a_grid_over_levels_planned_hierarchically_names_the_one_level_value():
    with pytest.raises(ValidationError, match=r"model\.levels\[0\] = 1: .*planner\.kind='hierarchical'"):
        SweepSpec(name="s", base={"task": "reach", "planner": {"kind": "hierarchical"}},
                  grid={"model.levels": [1, 2]})


def test_following_the_model_leaves_a_shared_planner_config_alone():
    from hjepa_core.configs.planner import PlannerConfig

    shared = PlannerConfig(device="cpu")  # kind unset
    one_level = ExperimentSpec(task="reach", model={"levels": 1}, planner=shared)
    two_levels = ExperimentSpec(task="reach", planner=shared)
    assert (one_level.planner.kind, two_levels.planner.kind, shared.kind) == ("flat", "hierarchical", "hierarchical")
