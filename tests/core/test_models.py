"""The H-JEPA model: configs, presets and parameter counts, shapes, ablations."""

from __future__ import annotations

import pytest
import torch
from pydantic import ValidationError

from hjepa_core.configs.model import AblationConfig, ModelConfig
from hjepa_core.configs.presets import CPU_PRESETS, PAPER_PRESETS, PAPER_TOLERANCE, PRESETS
from hjepa_core.models import HJEPA, count_parameters, parameter_count

IMAGE = 32  # small frames keep the CPU tests fast
PIXELS = {"obs_mode": "pixels"}  # these tests build frame encoders; a bare config observes state
B, N, H = 3, 5, 6


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """The test machine's cores are shared: one intra-op thread is faster and steadier."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def build(preset: str = "nano", ablations: AblationConfig | None = None, **overrides) -> HJEPA:
    torch.manual_seed(0)
    model = HJEPA(ModelConfig(**{"preset": preset, "image_size": IMAGE, **PIXELS, **overrides}), ablations)
    return model.eval()


def observation(model: HJEPA, batch: int = B, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    k = model.frame_stack
    obs = {"proprio": torch.randn(batch, k, model.proprio_dim, generator=g)}
    if model.obs_mode == "pixels":
        side = model.image_size
        obs["pixels"] = torch.randint(0, 256, (batch, k, side, side, 3), generator=g, dtype=torch.uint8)
    else:
        obs["state"] = torch.randn(batch, k, model.state_dim, generator=g)
    return obs


# ---------------------------------------------------------------- presets and parameter counts


@pytest.mark.parametrize("name", PAPER_PRESETS)
def test_paper_presets_match_table_iii_within_tolerance(name):
    preset = PRESETS[name]
    params = parameter_count(ModelConfig(preset=name, macro_action_dim=0, **PIXELS))  # Table III's: no macro-actions
    assert abs(params / (preset.paper_params_m * 1e6) - 1) <= PAPER_TOLERANCE, params
    levels = 2 if name.startswith("hier") else 1
    cfg = ModelConfig(preset=name)
    assert (cfg.levels, cfg.backbone, cfg.encoder_depth, cfg.predictor_depth) == (levels, "vit", 6, 4)
    assert cfg.latent_dims[:levels] == (512, 256)[:levels]  # Table VII


def test_cpu_presets_span_the_cpu_scale_and_grow():
    counts = [parameter_count(ModelConfig(preset=name, **PIXELS)) for name in CPU_PRESETS]
    assert counts == sorted(counts)
    assert 50_000 <= counts[0] and counts[-1] <= 2_500_000


def test_hier_k8_differs_from_hier_k4_only_in_the_stride():
    k4, k8 = ModelConfig(preset="hier_k4"), ModelConfig(preset="hier_k8")
    assert (k4.stride, k8.stride) == (4, 8)
    assert k4.model_dump(exclude={"preset", "stride"}) == k8.model_dump(exclude={"preset", "stride"})


def test_parameter_count_is_the_instantiated_online_modules_without_ema_copies():
    model = build("micro")
    every = sum(p.numel() for p in model.parameters())
    target = sum(p.numel() for p in [*model.target_encoder.parameters(), *model.target_lifts.parameters()])
    assert count_parameters(model) == every - target
    assert parameter_count(ModelConfig(preset="micro", image_size=IMAGE, **PIXELS)) == count_parameters(model)
    assert all(not p.requires_grad for p in model.target_encoder.parameters())


# ---------------------------------------------------------------- shapes (the planning interface)


@pytest.mark.parametrize("name", CPU_PRESETS)
def test_cpu_preset_shapes(name):
    model = build(name)
    d1, d2 = model.latent_dims
    assert (model.levels, model.strides, model.action_dim, model.frame_stack) == (2, (4,), 4, 1)  # CPU default: per-frame latent
    with torch.no_grad():
        z1 = model.encode(observation(model))
        goal = model.encode_goal(observation(model, seed=1))
        assert z1.shape == goal.shape == (B, d1)
        z2, goal2 = model.lift(z1, 2), model.lift(goal, 2, target=True)
        assert z2.shape == (B, d2) and model.lift(z1, 1) is z1
        subgoal = model.propose_subgoal(z2, goal2)
        assert subgoal.shape == (B, d2)
        rolled = model.rollout(z1[:1].expand(N, -1), torch.rand(N, H, 4) * 2 - 1, subgoal[:1].expand(N, -1))
        assert rolled.shape == (N, H, d1)
        assert model.rollout(z1, torch.zeros(B, H, 4), None).shape == (B, H, d1)
    # latents are layer-normalised (zero mean, unit RMS over dimensions)
    assert torch.allclose(z1.mean(-1), torch.zeros(B), atol=1e-5)
    assert torch.allclose(rolled.pow(2).mean(-1), torch.ones(N, H), atol=1e-3)


def test_paper_preset_vit_shapes():
    model = HJEPA(ModelConfig(preset="hier_k8", **PIXELS)).eval()
    with torch.no_grad():
        z1 = model.encode(observation(model, batch=2))
        assert z1.shape == (2, 512)
        assert model.propose_subgoal(model.lift(z1, 2), model.lift(z1, 2)).shape == (2, 256)
        assert model.rollout(z1, torch.zeros(2, 3, 4), model.lift(z1, 2)).shape == (2, 3, 512)
    assert model.strides == (8,)


def test_three_levels_and_state_mode():
    model = build("nano", levels=3, obs_mode="state", state_dim=13)
    assert model.strides == (4, 16) and len(model.latent_dims) == 3
    with torch.no_grad():
        z1 = model.encode(observation(model))
        z3 = model.lift(z1, 3)
        assert z3.shape == (B, model.latent_dims[2])
        assert model.propose_subgoal(z3, z3.flip(0), level=3).shape == z3.shape
        assert model.rollout(z1, torch.zeros(B, 2, 4), model.lift(z1, 2)).shape == (B, 2, model.latent_dims[0])


def test_one_level_model_takes_a_level1_goal():
    model = build("nano", levels=1)
    assert (model.levels, model.strides, len(model.lifts)) == (1, (), 0)
    with torch.no_grad():
        z1 = model.encode(observation(model))
        assert model.rollout(z1, torch.zeros(B, 2, 4), z1.flip(0)).shape == (B, 2, model.latent_dims[0])
        with pytest.raises(ValueError, match="level"):
            model.propose_subgoal(z1, z1)


def test_bad_inputs_name_what_is_wrong():
    model = build("nano")
    obs = observation(model)
    with pytest.raises(ValueError, match="pixels"):
        model.encode({**obs, "pixels": obs["pixels"][:, :, :16]})
    with pytest.raises(ValueError, match="proprio"):
        model.encode({"pixels": obs["pixels"]})
    z1 = model.encode(obs)
    with pytest.raises(ValueError, match="actions"):
        model.rollout(z1, torch.zeros(B, H, 3), None)
    with pytest.raises(ValueError, match="subgoal"):
        model.rollout(z1, torch.zeros(B, H, 4), z1)  # a level-1 latent where a level-2 sub-goal belongs


# ---------------------------------------------------------------- config validation


@pytest.mark.parametrize(
    ("fields", "named"),
    [
        ({"preset": "huge"}, "preset"),
        ({"preset": "nano", "stride": 1}, "stride"),
        ({"preset": "micro", "predictor_heads": 3}, "predictor_dim"),
        ({"preset": "tiny", "encoder_heads": 5}, "encoder_dim"),
        ({"preset": "nano", "latent_tokens": 3}, "latent_dims"),
        ({"preset": "nano", "latent_dims": (32,)}, "latent_dims"),
        ({"preset": "nano", "image_size": 36}, "image_size"),
        ({"preset": "nano", "levels": 4}, "levels"),
        ({"preset": "nano", "dropout": 0.1}, "dropout"),
    ],
)
def test_invalid_model_configs_name_the_field(fields, named):
    with pytest.raises(ValidationError, match=named):
        ModelConfig(**PIXELS, **fields)


def test_preset_overrides_and_round_trip():
    cfg = ModelConfig(preset="micro", levels=1, goal_fusion="concat")
    assert cfg.latent_dims == (64,) and cfg.predictor_dim == 64
    assert ModelConfig.model_validate_json(cfg.model_dump_json()) == cfg
    assert ModelConfig().preset == "micro"  # the CPU default preset


def test_a_bare_model_config_is_the_default_experiments_model():
    from hjepa_core.configs.experiment import ExperimentSpec
    from hjepa_core.configs.observation import DEFAULT_IMAGE_SIZE, DEFAULT_OBS_MODE

    for task in ("reach", "push", "wall", "doors"):
        assert ExperimentSpec(task=task, env={"task": task}).model == ModelConfig()
    bare = ModelConfig()
    assert (bare.obs_mode, bare.image_size, bare.action_proposal) == (DEFAULT_OBS_MODE, DEFAULT_IMAGE_SIZE, True)
    pixels = ExperimentSpec(task="push", env={"task": "push"}, data={"obs_mode": "pixels"}).model
    assert pixels == ModelConfig(obs_mode="pixels") and not pixels.action_proposal


# Resolved configs as checkpoints and stored specs hold them, written when a bare ModelConfig observed pixels.
STORED_MICRO = {
    "action_dim": 4, "backbone": "conv", "conv_channels": [16, 32, 32], "encoder_depth": 0, "encoder_dim": 64,
    "encoder_heads": 1, "frame_stack": 1, "goal_fusion": "attention", "image_size": 64, "inverse_dynamics": True,
    "latent_dims": [64, 32], "latent_tokens": 1, "levels": 2, "macro_action_dim": 8, "mlp_ratio": 2.0,
    "patch_size": 8, "predictor_depth": 2, "predictor_dim": 64, "predictor_heads": 4, "preset": "micro",
    "proprio_dim": 7, "proprio_velocity": False, "state_dim": None, "stride": 4,
}


@pytest.mark.parametrize(("obs_mode", "proposal"), [("pixels", False), ("state", True)])
def test_stored_model_configs_load_unchanged(obs_mode, proposal):
    """A stored config names its observation and proposal, so the defaults do not move what it means."""
    stored = {**STORED_MICRO, "obs_mode": obs_mode, "action_proposal": proposal}
    loaded = ModelConfig.model_validate(stored)
    assert loaded.model_dump(mode="json") == stored
    assert parameter_count(loaded.model_copy(update={"state_dim": 17})) == parameter_count(
        ModelConfig(preset="micro", obs_mode=obs_mode, state_dim=17))


# ---------------------------------------------------------------- ablations (Table V)


def rollout_with(model: HJEPA, subgoal: torch.Tensor) -> torch.Tensor:
    torch.manual_seed(1)
    z1, actions = torch.randn(B, model.latent_dims[0]), torch.randn(B, H, model.action_dim)
    with torch.no_grad():
        return model.rollout(torch.nn.functional.layer_norm(z1, z1.shape[-1:]), actions, subgoal)


@pytest.mark.parametrize("fusion", ["attention", "concat"])
def test_goal_token_conditions_rollouts_and_no_goal_token_removes_it(fusion):
    goals = torch.randn(2, B, 16)
    full = build("nano", goal_fusion=fusion)
    assert not torch.allclose(rollout_with(full, goals[0]), rollout_with(full, goals[1]))
    assert not torch.allclose(rollout_with(full, goals[0]), rollout_with(full, None))

    ablated = build("nano", AblationConfig(no_goal_token=True), goal_fusion=fusion)
    assert torch.equal(rollout_with(ablated, goals[0]), rollout_with(ablated, goals[1]))
    assert torch.equal(rollout_with(ablated, goals[0]), rollout_with(ablated, None))
    assert not hasattr(ablated.predictors[0].adapters["1"], "goal_in")


def test_goal_fusion_modes_differ_in_structure():
    attention, concat = build("nano", goal_fusion="attention"), build("nano", goal_fusion="concat")
    assert all(block.cross is not None for block in attention.predictors[0].blocks)
    assert all(block.cross is None for block in concat.predictors[0].blocks)


def test_no_level2_builds_no_level2_module():
    model = build("nano", AblationConfig(no_level2=True))
    assert (model.levels, model.strides, model.latent_dims) == (1, (), (32,))
    assert len(model.lifts) == 0 and len(model.target_lifts) == 0 and len(model.predictors) == 1
    assert list(model.predictors[0].adapters) == ["1"]
    assert count_parameters(model) < count_parameters(build("nano"))


def test_shared_predictor_is_one_module_for_both_timescales():
    shared = build("nano", AblationConfig(shared_predictor=True))
    assert shared.predictors[0] is shared.predictors[1]
    assert sorted(shared.predictors[0].adapters) == ["1", "2"]
    assert count_parameters(shared) < count_parameters(build("nano"))
    # a change to the one trunk changes both levels' predictions
    z1 = shared.encode(observation(shared))
    z2 = shared.lift(z1, 2)
    with torch.no_grad():
        before = (shared.rollout(z1, torch.zeros(B, 1, 4), z2), shared.propose_subgoal(z2, z2.flip(0)))
        shared.predictors[0].blocks[0].mlp[2].bias.add_(1.0)
        after = (shared.rollout(z1, torch.zeros(B, 1, 4), z2), shared.propose_subgoal(z2, z2.flip(0)))
    assert not torch.allclose(before[0], after[0]) and not torch.allclose(before[1], after[1])


def test_horizon_embedding_enters_the_prediction_unless_ablated():
    model = build("nano", AblationConfig(shared_predictor=True))
    subgoal = torch.randn(B, 16)
    before = rollout_with(model, subgoal)
    with torch.no_grad():
        model.predictors[0].horizon.weight.add_(1.0)
    assert not torch.allclose(before, rollout_with(model, subgoal))

    assert model.predictors[0].horizon.num_embeddings == 2  # one per timescale: 1 and K env steps
    ablated = build("nano", AblationConfig(shared_predictor=True, no_horizon_embedding=True))
    assert ablated.predictors[0].horizon is None
    assert not any("horizon" in name for name, _ in ablated.named_parameters())


def test_ablations_that_cannot_apply_are_rejected():
    from hjepa_core.configs.train import TrainSpec

    with pytest.raises(ValidationError, match="shared_predictor"):
        TrainSpec(model=ModelConfig(preset="nano", levels=1), ablations=AblationConfig(shared_predictor=True))


@pytest.mark.parametrize(
    "section, field, value",
    [("model", "predictor_dim", 10**6), ("model", "encoder_depth", 10**4), ("model", "latent_dims", (10**6, 64)),
     ("train", "steps", 10**12), ("train", "batch_size", 10**9)],
)
def test_absurd_sizes_are_refused_naming_the_field(section, field, value):
    from pydantic import ValidationError

    from hjepa_core.configs.model import ModelConfig
    from hjepa_core.configs.train import TrainConfig

    with pytest.raises(ValidationError, match=field):
        if section == "model":
            ModelConfig(preset="micro", **{field: value})
        else:
            TrainConfig(**{field: value})


# ---------------------------------------------------------------- motion in the latent


def test_the_velocity_indices_are_the_envs_ee_velocity():
    from hjepa_core.configs.model import PROPRIO_VELOCITY
    from hjepa_core.envs.tabletop import PROPRIO_LAYOUT, STATE_LAYOUT

    assert PROPRIO_VELOCITY == PROPRIO_LAYOUT["ee_vel"] == STATE_LAYOUT["ee_vel"]


@pytest.mark.parametrize("obs_mode", ["pixels", "state"])
def test_the_per_frame_latent_ignores_velocity_and_the_paper_stack_sees_it(obs_mode):
    """Default: one frame, no end-effector velocity (a moving history and the still goal compare like with
    like). The paper's stacked encoder (frame_stack=4, proprio_velocity=True) stays available."""
    extra = {"state_dim": 17} if obs_mode == "state" else {}
    per_frame = build("nano", obs_mode=obs_mode, **extra)
    paper = build("nano", obs_mode=obs_mode, frame_stack=4, proprio_velocity=True, **extra)
    assert per_frame.frame_stack == 1 and not per_frame.config.proprio_velocity
    for model, sees_velocity in ((per_frame, False), (paper, True)):
        obs = observation(model)
        moved = {key: value.clone() for key, value in obs.items()}
        moved["proprio"][..., 3:6] += 1.0
        if obs_mode == "state":
            moved["state"][..., 3:6] += 1.0
        with torch.no_grad():
            same = torch.allclose(model.encode(obs), model.encode(moved))
        assert same != sees_velocity
