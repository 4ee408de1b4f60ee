"""Scripted reach: head straight for the env's target, plus OU noise."""

from __future__ import annotations

import numpy as np

from hjepa_core.configs.policy import OUNoiseConfig
from hjepa_core.envs.tabletop import TabletopEnv
from hjepa_core.policies.base import OUNoise, to_action, toward


class ScriptedReach:
    """Moves the end-effector to `target_pos` at full speed, then holds it there. The gripper
    action is the noise alone."""

    name = "scripted_reach"

    def __init__(self, env: TabletopEnv, noise: OUNoiseConfig, rng: np.random.Generator):
        self.env = env
        self.noise = OUNoise(noise, rng)

    def reset(self) -> None:
        self.noise.reset()

    def act(self, obs: dict[str, np.ndarray] | None = None) -> np.ndarray:
        state = self.env.sim_state()
        action = np.zeros(4)
        action[:3] = toward(state["ee_pos"], state["target_pos"], self.env.cfg.max_step_m)
        return to_action(action + self.noise.sample())
