"""Dataset configs: what a collection is (CollectSpec) and how an experiment asks for data (DataConfig).

A dataset is identified by `CollectSpec.content_hash()`. The data *fraction* is not part of it:
fractions are nested prefixes of one collection chosen at load time (`open_dataset(path, fraction)`),
so the 25 %, 50 % and 100 % runs of a dataset-size sweep (paper Table IV) share one collection.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import Field

from hjepa_core.configs.base import StrictModel
from hjepa_core.configs.env import MAX_IMAGE_SIZE, MIN_IMAGE_SIZE, EnvConfig
from hjepa_core.configs.policy import PolicyMix
from hjepa_core.configs.seeds import MAX_DATA_SEED, MAX_TRAJECTORIES

PAPER_TRAJECTORIES = 200_000  # §VII-B; far beyond CPU scale, so not the default
DEFAULT_TRAJECTORIES = 300  # the CPU recipe: ~370 MiB of 64x64 pixels in memory at 100 steps
DEFAULT_SHARD_SIZE = 25  # trajectories per shard: one unit of (Ray) work, a few seconds to collect
DEFAULT_COMPRESSION_LEVEL = 6  # zlib default: ~5 ms per 64x64 100-step trajectory, ~50x smaller than raw

_ENV_DEFAULTS = EnvConfig.model_fields  # one source of truth for episode_steps, image_size, obs_mode


class CollectSpec(StrictModel):
    """One trajectory collection. Trajectory i resets its env and seeds its policy with
    `seeds.trajectory_seed(data_seed, i)`; its policy is picked deterministically from `policy_mix`.
    The episode length is `env.episode_steps` (one source of truth)."""

    env: EnvConfig
    trajectories: int = Field(ge=1, le=MAX_TRAJECTORIES, description="number of trajectories N")
    policy_mix: PolicyMix = Field(default_factory=PolicyMix)
    data_seed: int = Field(0, ge=0, le=MAX_DATA_SEED)
    shard_size: int = Field(DEFAULT_SHARD_SIZE, ge=1, le=MAX_TRAJECTORIES, description="trajectories per shard")
    compression_level: int = Field(
        DEFAULT_COMPRESSION_LEVEL, ge=0, le=9, description="zlib level of shard files; 0 stores uncompressed"
    )

    @property
    def episode_steps(self) -> int:
        return self.env.episode_steps

    @property
    def shard_count(self) -> int:
        return math.ceil(self.trajectories / self.shard_size)

    def shard_range(self, index: int) -> range:
        """The trajectory indices of shard `index`."""
        if not 0 <= index < self.shard_count:
            raise ValueError(f"shard index must be in [0, {self.shard_count}), got {index}")
        return range(index * self.shard_size, min((index + 1) * self.shard_size, self.trajectories))


class DataConfig(StrictModel):
    """The data part of an experiment spec.

    `trajectories` is the size of the whole collection; `fraction` is the share of it a run trains
    on (the first ceil(fraction x trajectories) trajectories). `collect_spec(task)` gives the
    collection to run, which is the same for every fraction.
    """

    trajectories: int = Field(DEFAULT_TRAJECTORIES, ge=1, le=MAX_TRAJECTORIES)
    fraction: float = Field(1.0, gt=0.0, le=1.0, description="nested-prefix share of the collection used")
    policy_mix: PolicyMix = Field(default_factory=PolicyMix)
    episode_steps: int = Field(_ENV_DEFAULTS["episode_steps"].default, ge=1)
    image_size: int = Field(_ENV_DEFAULTS["image_size"].default, ge=MIN_IMAGE_SIZE, le=MAX_IMAGE_SIZE)
    obs_mode: Literal["pixels", "state"] = _ENV_DEFAULTS["obs_mode"].default
    data_seed: int = Field(0, ge=0, le=MAX_DATA_SEED)
    shard_size: int = Field(DEFAULT_SHARD_SIZE, ge=1, le=MAX_TRAJECTORIES)

    def collect_spec(self, task: str, **env_overrides: Any) -> CollectSpec:
        """The collection for `task` ("reach" or "push"). `env_overrides` set other EnvConfig fields
        (e.g. `max_step_m=0.01`); the fields this config owns must be set here, not overridden."""
        owned = {"episode_steps", "image_size", "obs_mode"} & env_overrides.keys()
        if owned:
            raise ValueError(f"{sorted(owned)} are DataConfig fields; set them on DataConfig, not as env overrides")
        env = EnvConfig(
            task=task,
            episode_steps=self.episode_steps,
            image_size=self.image_size,
            obs_mode=self.obs_mode,
            **env_overrides,
        )
        return CollectSpec(
            env=env,
            trajectories=self.trajectories,
            policy_mix=self.policy_mix,
            data_seed=self.data_seed,
            shard_size=self.shard_size,
        )
