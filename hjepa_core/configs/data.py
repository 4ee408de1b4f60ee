"""Dataset configs: what a collection is (CollectSpec) and how an experiment asks for data (DataConfig).

A dataset is identified by `CollectSpec.content_hash()`. The data *fraction* is not part of it:
fractions are nested prefixes of one collection chosen at load time (`open_dataset(path, fraction)`),
so the 25 %, 50 % and 100 % runs of a dataset-size sweep (paper Table IV) share one collection.

A collection may mix tasks (`tasks`, paper §VII-D: one world model reused across Reach and Push, only the
goal changes). Both tasks share one scene, so their observations and actions have one layout; trajectory i
is collected on `tasks[i % len(tasks)]`, so every prefix (every data fraction) holds the tasks in equal
shares. A mixed collection does not depend on the task an experiment evaluates on: its `env.task` is
always `tasks[0]`, so a Reach and a Push experiment over the same mix share one collection and one training.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import AfterValidator, Field, model_serializer, model_validator

from hjepa_core.configs.base import StrictModel
from hjepa_core.configs.env import MAX_IMAGE_SIZE, MIN_IMAGE_SIZE, EnvConfig, TaskName
from hjepa_core.configs.observation import DEFAULT_IMAGE_SIZE, DEFAULT_OBS_MODE, ObsMode
from hjepa_core.configs.policy import PolicyMix
from hjepa_core.configs.seeds import MAX_DATA_SEED, MAX_TRAJECTORIES

PAPER_TRAJECTORIES = 200_000  # §VII-B; far beyond CPU scale, so not the default
# The CPU recipe (measured in docs/results-summary.md#cpu-recipe): state observations, 1,000 trajectories
# of the scripted experts. From pixels Push does not plan at the CPU recipe's training budget (the 3,000-step
# pixel latent does not place the block well enough: docs/results.md#push-from-pixels-encoder); the paper's
# 64x64 pixels and its mixture of random and scripted policies are the paper scale's, set explicitly
# (examples/paper/scales.yaml).
DEFAULT_TRAJECTORIES = 1000  # ~60 MiB of state vectors at 100 steps (1.2 GiB as 64x64 pixels)
DEFAULT_POLICY_FRACTIONS = {"scripted": 1.0}  # the action proposal learns the approach from the experts
DEFAULT_SHARD_SIZE = 25  # trajectories per shard: one unit of (Ray) work, a few seconds to collect
DEFAULT_COMPRESSION_LEVEL = 6  # zlib default: cheap to write, and 64x64 frames shrink about 50x

_ENV_DEFAULTS = EnvConfig.model_fields  # one source of truth for episode_steps
# Policies that exist in every task (`scripted` is the expert of each trajectory's own task).
MIXED_TASK_POLICIES = frozenset({"random", "scripted", "scripted_reach"})


def check_task_mix(tasks: tuple[str, ...] | None) -> tuple[str, ...] | None:
    """None (one task), or at least two distinct tasks."""
    if tasks is not None and (len(tasks) < 2 or len(set(tasks)) != len(tasks)):
        raise ValueError(f"tasks must name at least two distinct tasks (or be left out for one task), got {list(tasks)}")
    return tasks


TaskMix = Annotated[tuple[TaskName, ...] | None, AfterValidator(check_task_mix)]


class TaskMixConfig(StrictModel):
    """A config with a `tasks: TaskMix` field. One task (None) dumps without the key, as before the field
    existed, so the datasets, jobs and sweeps hashed then keep their hashes."""

    @model_serializer(mode="wrap")
    def _dump_without_one_task(self, handler: Any) -> dict[str, Any]:
        dump = handler(self)
        if dump.get("tasks", ()) is None:
            del dump["tasks"]
        return dump


class CollectSpec(TaskMixConfig):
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
    tasks: TaskMix = Field(
        None, description="a collection mixing tasks: trajectory i is collected on tasks[i % len(tasks)]; "
        "env.task must be tasks[0]. Left out: env.task alone"
    )


    @model_validator(mode="after")
    def _mix_is_canonical(self) -> CollectSpec:
        if self.tasks is None:
            return self
        if self.env.task != self.tasks[0]:
            raise ValueError(f"env.task ({self.env.task!r}) must be tasks[0] ({self.tasks[0]!r}) in a mixed collection")
        bad = sorted(set(self.policy_mix.fractions) - MIXED_TASK_POLICIES)
        if bad:
            raise ValueError(f"policy_mix.fractions: {bad} exist in one task only; a mixed collection "
                             f"takes {sorted(MIXED_TASK_POLICIES)}")
        return self


    @property
    def task_names(self) -> tuple[str, ...]:
        """Every task of the collection (one for a one-task collection)."""
        return self.tasks or (self.env.task,)

    def task_of(self, index: int) -> str:
        """The task trajectory `index` is collected on."""
        names = self.task_names
        return names[index % len(names)]

    def env_for(self, task: str) -> EnvConfig:
        """The env config of one of the collection's tasks (validated for that task)."""
        return EnvConfig.model_validate({**self.env.model_dump(), "task": task})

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


class DataConfig(TaskMixConfig):
    """The data part of an experiment spec.

    `trajectories` is the size of the whole collection; `fraction` is the share of it a run trains
    on (the first ceil(fraction x trajectories) trajectories). `collect_spec(task)` gives the
    collection to run, which is the same for every fraction.
    """

    trajectories: int = Field(DEFAULT_TRAJECTORIES, ge=1, le=MAX_TRAJECTORIES)
    fraction: float = Field(1.0, gt=0.0, le=1.0, description="nested-prefix share of the collection used")
    policy_mix: PolicyMix = Field(default_factory=lambda: PolicyMix(fractions=DEFAULT_POLICY_FRACTIONS))
    episode_steps: int = Field(_ENV_DEFAULTS["episode_steps"].default, ge=1)
    image_size: int = Field(DEFAULT_IMAGE_SIZE, ge=MIN_IMAGE_SIZE, le=MAX_IMAGE_SIZE)
    obs_mode: ObsMode = DEFAULT_OBS_MODE
    data_seed: int = Field(0, ge=0, le=MAX_DATA_SEED)
    shard_size: int = Field(DEFAULT_SHARD_SIZE, ge=1, le=MAX_TRAJECTORIES)
    tasks: TaskMix = Field(
        None, description="train on a collection that mixes these tasks (one world model for all of them, "
        "paper §VII-D); left out: the experiment's task alone"
    )


    def collect_spec(self, task: str, **env_overrides: Any) -> CollectSpec:
        """The collection for `task` ("reach" or "push"): that task alone, or the mix `tasks` (which must
        hold it; the collection is then the same whichever of its tasks is asked for). `env_overrides` set
        other EnvConfig fields (e.g. `max_step_m=0.01`); the fields this config owns must be set here."""
        owned = {"episode_steps", "image_size", "obs_mode"} & env_overrides.keys()
        if owned:
            raise ValueError(f"{sorted(owned)} are DataConfig fields; set them on DataConfig, not as env overrides")
        if self.tasks is not None:
            if task not in self.tasks:
                raise ValueError(f"data.tasks {list(self.tasks)} must include the task {task!r}")
            task = self.tasks[0]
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
            tasks=self.tasks,
        )
