"""Moving the end-effector of a wall task's env by hand (tests of Wall and Doors)."""

from __future__ import annotations

import numpy as np

from hjepa_core.envs import WallEnv
from hjepa_core.policies import make_policy


def placed(env: WallEnv, ee) -> WallEnv:
    env.set_sim_state({**env.sim_state(), "ee_pos": np.array(ee, dtype=np.float64)})
    return env


def ee_after(env: WallEnv, action, steps: int) -> np.ndarray:
    for _ in range(steps):
        env.step(np.array(action, dtype=np.float32))
    return env.sim_state()["ee_pos"]


def played(env: WallEnv, policy_name: str, episodes: int, on_step=None) -> list[bool]:
    """Success of `episodes` episodes (reset seeds 2000 + i, policy noise seed i); `on_step(before, after)` sees
    each step's end-effector positions."""
    outcomes = []
    for episode in range(episodes):
        env.reset(seed=2000 + episode)
        policy = make_policy(policy_name, env, np.random.default_rng(episode))
        policy.reset()
        for _ in range(env.cfg.episode_steps):
            before = env.sim_state()["ee_pos"]
            _, _, _, _, info = env.step(policy.act())
            if on_step is not None:
                on_step(before, env.sim_state()["ee_pos"])
        outcomes.append(info["success"])
    return outcomes
