"""What a data-collection policy is, and the correlated noise they share.

Collection policies may read simulator state (`env.sim_state()`): they only generate data and
are never used as learned planners. Each episode: `policy.reset()` after `env.reset()`, then
`action = policy.act(obs)` before every `env.step(action)`. Actions are float32 (4,) in [-1, 1].
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from hjepa_core.configs.policy import OUNoiseConfig
from hjepa_core.envs.tabletop import ACTION_DIM


class Policy(Protocol):
    name: str

    def reset(self) -> None: ...

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray: ...


class OUNoise:
    """Ornstein-Uhlenbeck noise per action dimension: x <- (1 - theta) x + sigma * N(0, 1).

    `reset` draws x from the stationary distribution, so the first action is not always zero."""

    def __init__(self, cfg: OUNoiseConfig, rng: np.random.Generator, dim: int = ACTION_DIM):
        self.cfg = cfg
        self.rng = rng
        self.dim = dim
        self.value = np.zeros(dim)

    def reset(self) -> None:
        self.value = self.cfg.stationary_std * self.rng.standard_normal(self.dim)

    def sample(self) -> np.ndarray:
        self.value = (1.0 - self.cfg.theta) * self.value + self.cfg.sigma * self.rng.standard_normal(self.dim)
        return self.value


def to_action(action: np.ndarray) -> np.ndarray:
    """Clip to the action box and cast to the action dtype."""
    return np.clip(action, -1.0, 1.0).astype(np.float32)


def toward(ee: np.ndarray, target: np.ndarray, max_step_m: float) -> np.ndarray:
    """The 3-d action that moves `ee` to `target` in one step if it can, else as far as it can
    along the straight line (scaled so the largest component is 1, keeping the direction)."""
    a = (np.asarray(target) - ee) / max_step_m
    largest = np.max(np.abs(a))
    return a / largest if largest > 1.0 else a
