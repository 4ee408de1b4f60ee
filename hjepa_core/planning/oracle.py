"""Oracle planner: CEM over copies of the TRUE simulator, with the manual baseline's costs.

An UPPER BOUND, not a method: it reads simulator state and replays every candidate sequence in a private
copy of the env (restored with `set_sim_state` before each one), so its only error is the planner's own
(sampling budget, horizon, cost design). Compared with the manual MPC it isolates the analytical model's
error. Slow by construction: samples x iterations x horizon simulator steps per action.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.planner import PlannerConfig
from hjepa_core.envs import make_env
from hjepa_core.envs.tabletop import ACTION_DIM
from hjepa_core.planning.cem import CEM
from hjepa_core.planning.costs import push_cost, reach_cost, wall_cost
from hjepa_core.planning.mpc import TabletopModel


class OraclePlanner:
    name = "oracle"
    reads_state = True
    upper_bound = True

    def __init__(self, cfg: PlannerConfig, env_cfg: EnvConfig) -> None:
        self.cfg = cfg.mpc
        # The copy never renders: state mode, same physics.
        self.sim = make_env(env_cfg.model_copy(update={"obs_mode": "state"}))
        dynamics = self.sim.dynamics_summary()
        self.task = env_cfg.task
        self.wall = dynamics.get("wall")
        self.contact_radius = TabletopModel(dynamics, cfg.mpc).contact_radius
        self.push_height = float(dynamics["table_height_m"]) + float(dynamics["block_half_size_m"])
        self.cem = CEM(cfg.mpc.cem, action_dim=ACTION_DIM, device="cpu")

    def reset(self, seed: int) -> None:
        self.cem.reset(seed)
        self.sim.reset(seed=seed)

    def simulate(self, sim_state: Mapping[str, np.ndarray], actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Replay each candidate [N, H, A] from `sim_state` in the copy -> ee, block [N, H, 3]."""
        n, horizon, _ = actions.shape
        ee = np.empty((n, horizon, 3), dtype=np.float32)
        block = np.empty((n, horizon, 3), dtype=np.float32)
        plan = actions.cpu().numpy()
        for i in range(n):
            self.sim.set_sim_state(dict(sim_state))
            for t in range(horizon):
                self.sim.step(plan[i, t])
                state = self.sim.sim_state()
                ee[i, t], block[i, t] = state["ee_pos"], state["block_pos"]
        return torch.from_numpy(ee), torch.from_numpy(block)

    def act_on_state(self, sim_state: Mapping[str, np.ndarray]) -> np.ndarray:
        target = torch.as_tensor(np.asarray(sim_state["target_pos"]), dtype=torch.float32)

        def score(actions: torch.Tensor) -> torch.Tensor:
            ee, block = self.simulate(sim_state, actions)
            if self.task == "reach":
                return -reach_cost(ee, target, actions, self.cfg.reach)
            if self.wall is not None:
                return -wall_cost(ee, target, actions, self.cfg.reach, self.wall)
            return -push_cost(ee, block, target, actions, self.cfg.push, self.contact_radius, self.push_height)

        return self.cem.plan(score)[0].numpy().astype(np.float32)
