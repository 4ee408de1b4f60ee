"""The H-JEPA model config (paper §III-B, §IV-D, Tables III, V, VII) and the Table V ablation flags.

A ModelConfig is either a preset name (the size table in `hjepa_core.configs.presets`) with optional
overrides, or every size field given explicitly (`preset=None`). After validation every field holds
a concrete value, so the config's canonical JSON and hash say exactly which network is built.

How the sizes map onto the network (see `hjepa_core.models`):
- f¹ (encoder) maps a k-stack of frames (or states) plus proprio to z¹ of size `latent_dims[0]`.
  `conv`: one stride-2 conv stage per entry of `conv_channels`; `vit`: patches of `patch_size`,
  `encoder_depth` transformer blocks of width `encoder_dim` with `encoder_heads` heads.
- f^(ℓ) (lift, ℓ ≥ 2) maps level ℓ-1 latents to level ℓ latents of size `latent_dims[ℓ-1]`.
- g^(ℓ) (predictors) are transformers of width `predictor_dim`, `predictor_depth` blocks,
  `predictor_heads` heads; each latent is split into `latent_tokens` tokens, so every latent size
  must divide into `latent_tokens`, and `predictor_dim` (and `encoder_dim` for vit) into its heads.
- Level ℓ ≥ 2 predicts `stride`^(ℓ-1) environment steps ahead (K for level 2, K² for level 3).
- Motion in the latent: the paper's f¹ sees a stack of k = 4 frames and the full proprio, velocity
  included (`frame_stack=4, proprio_velocity=True`). The CPU recipe's f¹ is per frame
  (`frame_stack=1, proprio_velocity=False`): the goal observation is still, and a latent that encodes
  motion makes every moving candidate look far from it. The tabletop's end-effector is kinematic, so
  one frame and the position determine what an action does; the block's own motion dies out within
  a step or two of friction.
- `inverse_dynamics` adds a small head that infers a_t from (z_t, z_{t+1}). It is not in the paper:
  without an inverse-dynamics term the planning of a peer implementation (eb_jepa) collapses, since
  nothing forces the latent to keep what the actions change (see `hjepa_core.training.objective`).
- `macro_action_dim` gives level 2 latent macro-actions (HWM): an action encoder over chunks of K
  primitive actions and an action-conditioned level-2 predictor beside Eq. 7's action-free one, so that
  level 2 can plan its sub-goal instead of regressing it (`hjepa_core.models.macro_actions`). Both
  level-2 predictors share the level-2 latent; `planner.level2` picks which one a planner uses.
- `action_proposal` adds the paper's "short action proposal" (§V-C), a goal-conditioned policy fitted on
  the trained model's frozen latents (`hjepa_core.models.proposal`). Not part of the world model, and not
  counted in P. By default on in state mode only: from the pixel recipe's latent the cloned policy
  reaches 10-15 % alone, and as CEM's prior it took Reach from 100 % to 30 % (validation seeds).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, model_validator

from hjepa_core.configs.base import StrictModel
from hjepa_core.configs.observation import DEFAULT_IMAGE_SIZE, DEFAULT_OBS_MODE, ObsMode
from hjepa_core.configs.presets import PRESETS

Backbone = Literal["conv", "vit"]
GoalFusion = Literal["concat", "attention"]

MAX_LEVELS = 3  # Appendix B
PAPER_FRAME_STACK = 4  # Table VII
# The CPU recipe's latent is per frame: one frame, and proprio without the end-effector velocity, so the
# latent of a moving observation compares like with like with the still goal's (see `proprio_velocity`).
DEFAULT_FRAME_STACK = 1
PROPRIO_VELOCITY = slice(3, 6)  # the ee_vel entries of the env's proprio (envs.tabletop.PROPRIO_LAYOUT)
PAPER_ACTION_DIM = 4  # §VII-A: 4-d end-effector deltas
PAPER_PROPRIO_DIM = 7  # §VII-A
DEFAULT_PRESET = "micro"  # the CPU default preset (planning benchmark and demo)
DEFAULT_MACRO_ACTION_DIM = 8  # HWM's latent macro-action size

# Fields a preset fills in; everything else (data shapes, goal fusion) is independent of size.
SIZE_FIELDS = (
    "backbone",
    "levels",
    "stride",
    "latent_dims",
    "encoder_dim",
    "encoder_depth",
    "encoder_heads",
    "patch_size",
    "conv_channels",
    "predictor_dim",
    "predictor_depth",
    "predictor_heads",
    "latent_tokens",
    "mlp_ratio",
)

# Upper bounds that only refuse absurd sizes (the paper's largest model is 512 wide, 6 deep).
MAX_WIDTH = 8192
MAX_DEPTH = 64
MAX_HEADS = 64


class ModelConfig(StrictModel):
    """Sizes and input shapes of one H-JEPA. Give `preset` (default: the CPU default preset) and
    override any field, or set `preset=None` and give every size field."""

    preset: str | None = Field(DEFAULT_PRESET, description="name in the preset table, or None for explicit sizes")

    backbone: Backbone = Field(description="f¹: conv (cheap on CPU) or vit (the paper's truncated ViT)")
    levels: int = Field(ge=1, le=MAX_LEVELS, description="hierarchy levels (Appendix B allows 3)")
    stride: int = Field(ge=1, description="K: level 2 predicts K env steps ahead, level 3 K² (Table VII: 4 or 8)")
    latent_dims: tuple[int, ...] = Field(description="latent size per level (Table VII: 512, 256)")
    encoder_dim: int = Field(ge=1, le=MAX_WIDTH, description="width of the encoder's features / tokens")
    encoder_depth: int = Field(ge=0, le=MAX_DEPTH, description="vit: transformer blocks (Table VII: 6)")
    encoder_heads: int = Field(ge=1, le=MAX_HEADS, description="vit: attention heads")
    patch_size: int = Field(ge=1, description="vit: square patch side in pixels")
    conv_channels: tuple[int, ...] = Field(description="conv: output channels of each stride-2 stage")
    predictor_dim: int = Field(ge=1, le=MAX_WIDTH, description="width of every predictor g^(ℓ)")
    predictor_depth: int = Field(ge=1, le=MAX_DEPTH, description="transformer blocks per predictor (Table VII: 4)")
    predictor_heads: int = Field(ge=1, le=MAX_HEADS, description="attention heads per predictor block")
    latent_tokens: int = Field(ge=1, description="tokens each latent is split into inside a predictor")
    mlp_ratio: float = Field(gt=0, description="hidden width of transformer MLPs over their width")

    inverse_dynamics: bool = Field(
        True, description="build the inverse-dynamics head a_t ≈ h(z_t, z_{t+1}) (trained with lambda_idm)"
    )
    macro_action_dim: int = Field(
        DEFAULT_MACRO_ACTION_DIM, ge=0, le=MAX_WIDTH, description="m: size of level 2's latent macro-actions, "
        "the encoded chunks of K primitive actions that level 2's action-conditioned predictor rolls out and "
        "level-2 planning searches (`hjepa_core.models.macro_actions`; models with levels >= 2). 0 builds "
        "the paper's action-free level 2 (Eq. 7) alone, which `planner.level2: predict` uses either way"
    )
    action_proposal: bool = Field(
        None, description="fit the action proposal a_t ≈ pi(z_t, c¹) after training, cloned from the data's "
        "actions toward hindsight goals on the frozen latents (TrainConfig.proposal); planners use it as CEM's "
        "prior. Left out: on for state observations, off for pixels, where the pixel recipe's latent is too "
        "coarse to clone from and the prior hurts (docs/results.md#action-proposal)"
    )
    goal_fusion: GoalFusion = Field(
        "attention", description="concat: goal token joins the sequence; attention: tokens cross-attend (§XIII-A)"
    )
    frame_stack: int = Field(
        DEFAULT_FRAME_STACK, ge=1, description="k frames per observation (Table VII: 4; the CPU recipe: 1, per frame)"
    )
    proprio_velocity: bool = Field(
        False,
        description="f¹ sees the end-effector velocity entries of proprio (the paper's stacked encoder: True). "
        "Off by default: the goal is still, so a latent that carries motion ranks every moving candidate "
        "far from it (the energy-landscape probe, `hjepa_core.evaluation.probe`)",
    )
    obs_mode: ObsMode = DEFAULT_OBS_MODE
    image_size: int = Field(DEFAULT_IMAGE_SIZE, ge=8, description="square frame side in pixels")
    action_dim: int = Field(PAPER_ACTION_DIM, ge=1)
    proprio_dim: int = Field(PAPER_PROPRIO_DIM, ge=1)
    state_dim: int | None = Field(None, ge=1, description="state mode: size of `state`; None = take the dataset's")

    @model_validator(mode="before")
    @classmethod
    def _fill_from_preset(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        name = data.get("preset", DEFAULT_PRESET)
        if name is None:
            return data
        if name not in PRESETS:
            raise ValueError(f"preset: unknown preset {name!r}; known presets: {', '.join(PRESETS)}")
        sizes = dict(PRESETS[name].sizes)
        levels = data.get("levels", sizes["levels"])
        if "latent_dims" not in data and isinstance(levels, int):
            sizes["latent_dims"] = tuple(sizes["latent_dims"][:levels])  # the table lists MAX_LEVELS sizes
        return {**sizes, **data}

    @model_validator(mode="before")
    @classmethod
    def _proposal_by_observation(cls, data: Any) -> Any:
        if isinstance(data, dict) and data.get("action_proposal") is None:
            data = {**data, "action_proposal": data.get("obs_mode", cls.model_fields["obs_mode"].default) == "state"}
        return data

    @model_validator(mode="after")
    def _check_shapes(self) -> ModelConfig:
        if self.levels >= 2 and self.stride < 2:
            raise ValueError(f"stride: K must be >= 2 with levels={self.levels} (got {self.stride})")
        if len(self.latent_dims) != self.levels:
            raise ValueError(f"latent_dims: need one size per level ({self.levels}), got {self.latent_dims}")
        for level, dim in enumerate(self.latent_dims, start=1):
            if dim > MAX_WIDTH:
                raise ValueError(f"latent_dims: level-{level} size {dim} exceeds the limit {MAX_WIDTH}")
            if dim < 1 or dim % self.latent_tokens:
                raise ValueError(
                    f"latent_dims: level-{level} size {dim} does not divide into latent_tokens={self.latent_tokens}"
                )
        if self.predictor_dim % self.predictor_heads:
            raise ValueError(
                f"predictor_dim: {self.predictor_dim} does not divide into predictor_heads={self.predictor_heads}"
            )
        if self.obs_mode == "pixels" and self.backbone == "vit":
            if self.encoder_dim % self.encoder_heads:
                raise ValueError(
                    f"encoder_dim: {self.encoder_dim} does not divide into encoder_heads={self.encoder_heads}"
                )
            if self.image_size % self.patch_size:
                raise ValueError(f"patch_size: {self.patch_size} does not divide image_size={self.image_size}")
        if self.obs_mode == "pixels" and self.backbone == "conv":
            if not self.conv_channels:
                raise ValueError("conv_channels: the conv backbone needs at least one stage")
            if self.image_size % 2 ** len(self.conv_channels):
                raise ValueError(
                    f"image_size: {self.image_size} is not divisible by 2^{len(self.conv_channels)} "
                    f"(one halving per conv_channels stage)"
                )
        return self

    @property
    def strides(self) -> tuple[int, ...]:
        """Env steps each level above the first predicts ahead: (K,) for two levels, (K, K²) for three."""
        return tuple(self.stride**level for level in range(1, self.levels))


class AblationConfig(StrictModel):
    """Table V's ablations (goal fusion concat vs attention is `ModelConfig.goal_fusion`)."""

    no_level2: bool = Field(False, description="build level 1 only: no f², no g² (flat model)")
    no_goal_token: bool = Field(False, description="g¹ gets no sub-goal/goal token: predictions ignore the goal")
    no_var_reg: bool = Field(False, description="drop the variance term (Eq. 10) from the loss")
    shared_predictor: bool = Field(False, description="one predictor module serves every timescale")
    no_horizon_embedding: bool = Field(False, description="predictors get no learned horizon token")

    def levels(self, model: ModelConfig) -> int:
        """Levels actually built: 1 under no_level2, else the config's."""
        return 1 if self.no_level2 else model.levels
