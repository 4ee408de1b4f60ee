"""Data-collection policies (paper §VII-B): correlated random exploration, scripted reach,
scripted push and scripted wall reach (Wall, Doors), each with Ornstein-Uhlenbeck noise. `make_policy` builds one by name; a
`PolicyMix` (hjepa_core.configs.policy) says which name collects each trajectory."""

from __future__ import annotations

import numpy as np

from hjepa_core.configs.policy import OUNoiseConfig, PolicyMix
from hjepa_core.envs.tabletop import TabletopEnv
from hjepa_core.policies.base import OUNoise, Policy
from hjepa_core.policies.exploration import RandomExploration
from hjepa_core.policies.push import ScriptedPush
from hjepa_core.policies.reach import ScriptedReach
from hjepa_core.policies.wall import ScriptedWall

SCRIPTED_FOR_TASK = {"reach": "scripted_reach", "push": "scripted_push", "wall": "scripted_wall", "doors": "scripted_wall"}
POLICY_NAMES = ("random", "scripted", "scripted_reach", "scripted_push", "scripted_wall")


def make_policy(name: str, env, rng: np.random.Generator, noise: OUNoiseConfig | None = None) -> Policy:
    """The policy `name` acting in `env` (a TabletopEnv, or a Gymnasium wrapper of one).

    `noise` defaults to the PolicyMix default for that policy; `rng` drives the noise only."""
    base: TabletopEnv = getattr(env, "unwrapped", env)
    if name not in POLICY_NAMES:
        raise ValueError(f"policy name must be one of {POLICY_NAMES}, got {name!r}")
    if name == "scripted":
        name = SCRIPTED_FOR_TASK[base.cfg.task]
    if noise is None:
        noise = PolicyMix().noise_for(name)
    if name == "random":
        return RandomExploration(noise, rng)
    if name == "scripted_reach":
        return ScriptedReach(base, noise, rng)
    if name == "scripted_wall":
        return ScriptedWall(base, noise, rng)
    return ScriptedPush(base, noise, rng)


__all__ = [
    "POLICY_NAMES",
    "OUNoise",
    "Policy",
    "PolicyMix",
    "RandomExploration",
    "ScriptedPush",
    "ScriptedReach",
    "ScriptedWall",
    "make_policy",
]
