"""Closed-loop evaluation configs (paper §IV-F, §VII-E, Appendix C) and the evaluate stage's spec."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, ValidationInfo, field_validator, model_serializer, model_validator

from hjepa_core.configs.base import StrictModel
from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.planner import PlannerConfig
from hjepa_core.configs.seeds import (
    MAX_EPISODES,
    MAX_RUN_SEED,
    MAX_VALIDATION_RUN_SEED,
    VALIDATION_EPISODES_PER_RUN_SEED,
    evaluation_seed,
    validation_run_seed,
)

Split = Literal["evaluation", "validation"]


class ProbeConfig(StrictModel):
    """The energy-landscape probe (`hjepa_core.evaluation.probe`): a diagnostic that reads simulator state."""

    states: int = Field(15, ge=0, le=1000, description="probe states on validation seeds (0: skip the probe)")
    first_state: int = Field(0, ge=0, description="validation episode index of the first probe state")
    warmup: Literal["auto", "random", "expert"] = Field(
        "auto",
        description="how a probe state is reached after reset: `random` holds one random direction (a moving "
        "history), `expert` runs the task's scripted expert (on Push it brings the pusher to the block, so "
        "that candidates differ in where the block ends); `auto`: random on Reach, expert on Push",
    )
    warmup_steps: int = Field(6, ge=0, le=100, description="Reach: warm-up steps before probing")
    push_warmup_steps: int = Field(15, ge=0, le=100, description="Push: warm-up steps before probing")
    improve_margin_m: float = Field(0.02, ge=0, description="'improves': ends at least this much closer")
    contact_onset_m: float = Field(0.005, gt=0, description="Push contact figure: the block has started to move")
    contact_max_steps: int = Field(
        60, ge=1, le=1000, description="Push contact figure: expert steps allowed for the push to start"
    )


class EvalConfig(StrictModel):
    """How many closed-loop episodes, what to record, and how success is judged."""

    episodes: int = Field(20, ge=1, le=MAX_EPISODES)
    media_episodes: int = Field(2, ge=0, description="the first this many episodes are saved as GIFs")
    success_threshold_m: float | None = Field(
        None, gt=0, description="None: the env's own success (EnvConfig.success_threshold_m); else distance below this"
    )
    prediction_horizons: tuple[int, ...] = Field(
        (1, 2, 4, 8), description="steps ahead at which latent prediction error is measured (Appendix C)"
    )
    prediction_windows: int = Field(64, ge=0, description="held-out windows for latent prediction error (0: skip)")
    diversity_goals: int = Field(
        4, ge=0, description="goals of other episodes planned from the first start (Appendix C; 0 or 1: skip)"
    )
    torch_threads: int = Field(
        1, ge=0, description="torch intra-op threads while evaluating (0: leave torch's setting); planning's small "
        "batched ops run fastest on one, and several threads on a shared CPU can be many times slower",
    )
    batched: bool = Field(
        True, description="play all episodes in lockstep, every live episode planned in one batched call (one env "
        "and one seeded random stream each, so each episode is the one played alone); false: one episode after "
        "another. The oracle is always played one episode after another",
    )
    probe: ProbeConfig = Field(default_factory=ProbeConfig)
    media_fps: int = Field(10, ge=1, le=60)
    media_scale: int = Field(2, ge=1, le=8, description="nearest-neighbour upscaling of GIF frames (more where a "
                             "panel would be under 192 pixels high)")

    @model_serializer(mode="wrap")
    def _dump_without_the_default_batching(self, handler: Any) -> dict[str, Any]:
        # How episodes are scheduled does not change them: the default dumps as before the field existed, so
        # stored evaluate jobs keep their keys and content hashes.
        dump = handler(self)
        if dump.get("batched") is True:
            del dump["batched"]
        return dump

    @field_validator("media_episodes")
    @classmethod
    def _media_within_episodes(cls, media: int, info: ValidationInfo) -> int:
        episodes = info.data.get("episodes")
        if episodes is not None and media > episodes:
            raise ValueError(f"media_episodes ({media}) must not exceed episodes ({episodes})")
        return media

    @field_validator("prediction_horizons")
    @classmethod
    def _positive_horizons(cls, horizons: tuple[int, ...]) -> tuple[int, ...]:
        if any(h < 1 for h in horizons):
            raise ValueError(f"prediction_horizons must all be >= 1, got {horizons}")
        return tuple(sorted(set(horizons)))


class EvalSpec(StrictModel):
    """What the evaluate stage needs besides a checkpoint: the task, the planner, the protocol, the run seed.

    Episode i resets the env with `evaluation_seed(seed, i)`, disjoint from every training trajectory seed.
    On the validation split (`split: validation`, for tuning; never set by an experiment, whose runs are
    always measured on evaluation seeds) it resets with `validation_run_seed(seed, i)` instead.
    """

    env: EnvConfig
    planner: PlannerConfig = Field(default_factory=PlannerConfig)
    evaluation: EvalConfig = Field(default_factory=EvalConfig)
    seed: int = Field(0, ge=0, le=MAX_RUN_SEED)
    split: Split = Field("evaluation", description="the episode seeds: `evaluation` (reported) or `validation` (tuning)")

    @model_validator(mode="after")
    def _fits_the_validation_range(self) -> EvalSpec:
        if self.split == "validation":
            if self.seed > MAX_VALIDATION_RUN_SEED:
                raise ValueError(f"seed: a validation run seed must be in [0, {MAX_VALIDATION_RUN_SEED}], got {self.seed}")
            if self.evaluation.episodes > VALIDATION_EPISODES_PER_RUN_SEED:
                raise ValueError(f"evaluation.episodes: a validation run seed has {VALIDATION_EPISODES_PER_RUN_SEED} "
                                 f"episodes, got {self.evaluation.episodes}")
        return self

    @model_serializer(mode="wrap")
    def _dump_without_the_default_split(self, handler: Any) -> dict[str, Any]:
        # The evaluation split dumps as before the field existed, so stored evaluate jobs keep their keys.
        dump = handler(self)
        if dump.get("split") == "evaluation":
            del dump["split"]
        return dump

    def episode_seed(self, episode: int) -> int:
        """The env seed of episode `episode` (also the planner's seed for it)."""
        if self.split == "validation":
            return validation_run_seed(self.seed, episode)
        return evaluation_seed(self.seed, episode)
