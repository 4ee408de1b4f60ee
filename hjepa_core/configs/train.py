"""Training configs (paper §III-C, Table VII) and the train stage's spec.

Defaults: AdamW, lr 2e-4 and EMA momentum 0.996 from Table VII (the momentum rises linearly to 1.0
over training, as in I-JEPA), batch 64 and 3,000 steps (the CPU recipe; Table VII's batch is 128); the loss weights are VICReg's 25 / 25 / 1 (prediction /
variance / covariance), which peer implementations found necessary to keep a small conv encoder from
collapsing on near-uniform tabletop images. The paper gives no weight decay; 0.05 is I-JEPA's start.
The inverse-dynamics weight `lambda_idm` (not in the paper) is 1.0; see `hjepa_core.training.objective`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from hjepa_core.configs.base import StrictModel
from hjepa_core.configs.model import MAX_LEVELS, AblationConfig, ModelConfig
from hjepa_core.configs.seeds import MAX_RUN_SEED

# Level 2's macro rollout is trained over this many macro-actions; the level-2 CEM plans no further by default
# (`MacroCEMConfig.horizon`): beyond it the rollout's predictions are untrained.
MACRO_ROLLOUT_STEPS = 4

VICREG_PREDICTION_WEIGHT = 25.0
VICREG_VARIANCE_WEIGHT = 25.0
VICREG_COVARIANCE_WEIGHT = 1.0

# The CPU recipe: 3,000 steps at batch 64 train the per-frame micro model on state observations, the
# proposal's fit included, on one CPU core; 64x64 frames cost several times as much (measured times:
# docs/results-summary.md#cpu-recipe). Table VII's batch is 128 (examples/recipes/paper_train.yaml).
CPU_RECIPE_STEPS = 3000
CPU_RECIPE_BATCH_SIZE = 64

# Upper bounds that only refuse absurd requests (a typo of extra zeros), far above any real run.
MAX_STEPS = 10_000_000
MAX_BATCH_SIZE = 65_536


class CollapseConfig(StrictModel):
    """When the collapse detector (`hjepa_core.training.collapse`) flags a run (§XIII-B).

    Latents are layer-normalised (unit RMS per vector), so a healthy per-dimension std across the
    batch is of order 0.3-1 and a collapsed one approaches 0; RankMe of a collapsed batch approaches 1."""

    min_std: float = Field(0.05, ge=0, description="flag when the mean per-dimension std falls below this")
    min_rankme: float = Field(1.5, ge=0, description="flag when RankMe (effective rank) falls below this")
    warmup_steps: int = Field(100, ge=0, description="no flags before this step")
    patience: int = Field(3, ge=1, description="consecutive flagged checks (one per log_every) before collapse")
    stop: bool = Field(True, description="stop training when collapse is detected")


class ProposalFitConfig(StrictModel):
    """Fitting the action proposal (`hjepa_core.training.proposal`) on the trained world model's frozen
    latents, after the last step. Not in the paper; chosen on validation seeds (docs/results.md#action-proposal)."""

    steps: int = Field(3000, ge=0, le=MAX_STEPS, description="AdamW steps, at most train.steps (a short training "
                       "gets a fit no longer than itself); 0 leaves the model without a proposal")
    batch_size: int = Field(256, ge=1, le=MAX_BATCH_SIZE)
    lr: float = Field(1e-3, gt=0)
    weight_decay: float = Field(1e-4, ge=0)
    input_noise: float = Field(
        0.02, ge=0, description="std of the noise on the latent input: planning asks the proposal at predicted "
        "latents, which miss the encoded ones by about the rollout error"
    )


class TrainConfig(StrictModel):
    """Optimisation, loss weights (Eq. 12), EMA schedule (Eq. 8), logging and checkpoints."""

    steps: int = Field(CPU_RECIPE_STEPS, ge=1, le=MAX_STEPS, description="optimizer steps (the CPU recipe's count; its measured time: docs/results-summary.md#cpu-recipe)")
    batch_size: int = Field(
        CPU_RECIPE_BATCH_SIZE, ge=2, le=MAX_BATCH_SIZE, description="Table VII: 128; the CPU recipe: 64 (>= 2 for batch statistics)"
    )
    lr: float = Field(2e-4, gt=0, description="Table VII: 2e-4 (AdamW)")
    weight_decay: float = Field(0.05, ge=0)
    betas: tuple[float, float] = (0.9, 0.999)
    warmup_steps: int = Field(0, ge=0, description="linear learning-rate warm-up from 0")
    grad_clip_norm: float | None = Field(1.0, gt=0, description="clip the gradient norm; None = no clipping")

    ema_momentum: float = Field(0.996, ge=0, lt=1, description="Table VII: EMA momentum at step 0")
    ema_momentum_end: float = Field(1.0, ge=0, le=1, description="momentum reached linearly at the last step")

    lambda_pred: tuple[float, ...] = Field(
        (VICREG_PREDICTION_WEIGHT,) * MAX_LEVELS,
        description="Eq. 12: weight of each level's prediction loss (level 1: one-step teacher-forced)",
    )
    lambda_rollout: float = Field(
        VICREG_PREDICTION_WEIGHT, ge=0, description="weight of level 1's multi-step rollout prediction loss"
    )
    lambda_macro: float = Field(
        VICREG_PREDICTION_WEIGHT, ge=0, description="weight of level 2's macro-action rollout prediction loss "
        "(models built with latent macro-actions)"
    )
    macro_rollout_steps: int = Field(
        MACRO_ROLLOUT_STEPS, ge=1, le=64, description="macro-actions (of K env steps each) in level 2's multi-step rollout loss; "
        "fewer where the episodes are too short to hold them"
    )
    lambda_idm: float = Field(
        1.0, ge=0, description="weight of the inverse-dynamics loss (models built with inverse_dynamics)"
    )
    proposal: ProposalFitConfig = Field(
        default_factory=ProposalFitConfig, description="the action proposal's fit after training (models built with one)"
    )
    lambda_var: float = Field(VICREG_VARIANCE_WEIGHT, ge=0, description="Eq. 12: weight of Eq. 10")
    lambda_cov: float = Field(VICREG_COVARIANCE_WEIGHT, ge=0, description="Eq. 12: weight of Eq. 11")
    var_gamma: float = Field(1.0, gt=0, description="Eq. 10: target per-dimension std γ")
    var_eps: float = Field(1e-4, gt=0, description="Eq. 10: added to the variance under the square root")
    smooth_l1_beta: float = Field(1.0, gt=0, description="Eq. 9: SmoothL1 switch point")

    rollout_horizon: int = Field(4, ge=1, description="steps of the multi-step rollout loss")
    teacher_forcing_steps: int = Field(
        1, ge=1, description="window positions t … t+T-1 encoded online for one-step losses (<= rollout_horizon)"
    )
    subgoal_token: Literal["hindsight_goal", "stride_target"] = Field(
        "hindsight_goal",
        description="level 1's training sub-goal token: the lifted hindsight goal at g >= t+K (as level 2 "
        "is trained), or the lifted target latent of t+K itself",
    )
    goal_dropout: float = Field(
        0.1, ge=0, lt=1, description="share of samples whose sub-goal token is the null token (trains goal=None)"
    )

    log_every: int = Field(10, ge=1, description="metrics every this many steps (and at step 0)")
    checkpoint_every: int = Field(500, ge=1, description="write out/ckpt-STEP.pt every this many steps")
    collapse: CollapseConfig = Field(default_factory=CollapseConfig)
    probe_states: int = Field(
        5, ge=0, le=100, description="energy-landscape probe states at every checkpoint, logged by step (0: off)"
    )

    device: Literal["auto", "cpu", "cuda"] = Field("auto", description="auto: CUDA when present, else CPU")
    amp: bool = Field(True, description="mixed precision on CUDA (bf16 where supported, else fp16 + GradScaler)")

    @model_validator(mode="after")
    def _check(self) -> TrainConfig:
        if any(w < 0 for w in self.lambda_pred):
            raise ValueError(f"lambda_pred: weights must be >= 0, got {self.lambda_pred}")
        if self.teacher_forcing_steps > self.rollout_horizon:
            raise ValueError(
                f"teacher_forcing_steps: {self.teacher_forcing_steps} exceeds rollout_horizon={self.rollout_horizon}"
            )
        if self.ema_momentum_end < self.ema_momentum:
            raise ValueError(
                f"ema_momentum_end: {self.ema_momentum_end} is below ema_momentum={self.ema_momentum}"
            )
        return self


class TrainSpec(StrictModel):
    """What determines a training run: the train stage is `train(spec, dataset, out)`."""

    model: ModelConfig = Field(default_factory=ModelConfig)
    ablations: AblationConfig = Field(default_factory=AblationConfig)
    train: TrainConfig = Field(default_factory=TrainConfig)
    data_fraction: float = Field(1.0, gt=0, le=1, description="nested prefix of the dataset's trajectories")
    seed: int = Field(0, ge=0, le=MAX_RUN_SEED, description="seeds torch, numpy and the window sampler")

    @model_validator(mode="after")
    def _check(self) -> TrainSpec:
        levels = self.levels
        if len(self.train.lambda_pred) < levels:
            raise ValueError(f"train.lambda_pred: {len(self.train.lambda_pred)} weights for {levels} levels")
        if self.ablations.shared_predictor and levels < 2:
            raise ValueError("ablations.shared_predictor: needs levels >= 2 (one module serving several timescales)")
        return self

    @property
    def levels(self) -> int:
        """Levels actually built (1 under the no_level2 ablation)."""
        return self.ablations.levels(self.model)

    @property
    def strides(self) -> tuple[int, ...]:
        return self.model.strides[: self.levels - 1]

    def window_horizon(self, episode_steps: int | None = None) -> int:
        """R of the window sampler: the segment must reach the rollout loss's end and every stride, and the
        macro rollout's last chunk as far as episodes of `episode_steps` hold it (the macro rollout loss
        then covers as many macro-actions as fit, at most `train.macro_rollout_steps`)."""
        base = max(self.train.rollout_horizon, *self.strides, 1)
        if not self.has_macro_actions:
            return base
        macro = self.train.macro_rollout_steps * self.strides[0]
        if episode_steps is not None:
            macro = min(macro, episode_steps - self.model.frame_stack)
        return max(base, macro)

    @property
    def has_macro_actions(self) -> bool:
        """Whether the model built has level 2's latent macro-actions."""
        return self.levels >= 2 and self.model.macro_action_dim > 0

    @property
    def goal_min_offset(self) -> int:
        """Hindsight goals lie at least this far ahead: the largest stride (K for a flat model)."""
        return max(self.strides, default=self.model.stride)
