"""Correlated random exploration: Ornstein-Uhlenbeck actions (smooth, not white noise)."""

from __future__ import annotations

import numpy as np

from hjepa_core.configs.policy import OUNoiseConfig
from hjepa_core.policies.base import OUNoise, to_action


class RandomExploration:
    """Actions are an OU process per dimension (gripper included), clipped to [-1, 1]."""

    name = "random"

    def __init__(self, noise: OUNoiseConfig, rng: np.random.Generator):
        self.noise = OUNoise(noise, rng)

    def reset(self) -> None:
        self.noise.reset()

    def act(self, obs: dict[str, np.ndarray] | None = None) -> np.ndarray:
        return to_action(self.noise.sample())
