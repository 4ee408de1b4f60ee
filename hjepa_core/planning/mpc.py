"""Manual MPC baseline (paper §VII-C): CEM over an analytical model of the tabletop with hand-engineered costs.

The analytical model uses only the constants of `env.dynamics_summary()`:

- kinematic end-effector: ee' = clip(ee + max_step_m * a[:3], workspace_low, workspace_high) (exact for this
  env, whose end-effector is a mocap body), stopped at the wall task's wall as the env stops it (exact too);
- simplified contact for pushing: seen from above the block is a disc of radius
  `block_radius_scale * block_half_size_m`; while the end-effector sphere is low enough to touch it
  (its bottom below the block top) and their discs overlap, the block is moved out of the overlap along
  the line between the centres (`push_efficiency` of the penetration). Quasi-static: no sliding after
  contact ends, no rotation, no toppling. Checked `substeps` times along each straight move.

This planner READS SIMULATOR STATE (end-effector, block and target positions): it is a baseline, not a
learned planner, and the evaluation report says so.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from hjepa_core.configs.planner import MPCConfig, PlannerConfig
from hjepa_core.planning.cem import CEM, BatchCEM
from hjepa_core.envs.tabletop import ACTION_DIM
from hjepa_core.planning.costs import push_cost, reach_cost, wall_cost

XY = slice(0, 2)


class TabletopModel:
    """The analytical dynamics, batched over candidate action sequences."""

    def __init__(self, dynamics: Mapping[str, Any], cfg: MPCConfig, device: torch.device | str = "cpu") -> None:
        self.task = dynamics["task"]
        self.max_step = float(dynamics["max_step_m"])
        self.low = torch.tensor(dynamics["workspace_low"], dtype=torch.float32, device=device)
        self.high = torch.tensor(dynamics["workspace_high"], dtype=torch.float32, device=device)
        self.ee_radius = float(dynamics["ee_radius_m"])
        self.block_half = float(dynamics["block_half_size_m"])
        self.block_top = float(dynamics["table_height_m"]) + 2 * self.block_half
        self.contact_radius = self.ee_radius + cfg.contact.block_radius_scale * self.block_half
        self.contact = cfg.contact
        self.wall = dynamics.get("wall")  # the wall task's wall and door (`hjepa_core.envs.wall_geometry`)

    def push(self, ee: torch.Tensor, block: torch.Tensor) -> torch.Tensor:
        """Move the block out of the end-effector's disc where they overlap at touching height."""
        away = block[..., XY] - ee[..., XY]
        distance = away.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        penetration = (self.contact_radius - distance).clamp_min(0.0)
        touching = (ee[..., 2:3] - self.ee_radius) < self.block_top
        moved = block[..., XY] + self.contact.push_efficiency * penetration * touching * away / distance
        return torch.cat([moved, block[..., 2:]], -1)

    def stop_at_wall(self, old: torch.Tensor, new: torch.Tensor) -> torch.Tensor:
        """The wall task's kinematic stop (`hjepa_core.envs.wall_geometry.move_axis_by_axis`), batched: the move
        old -> new [N, 3] made along x, then y, each stopped at the wall's faces inflated by the pusher's radius."""
        wall = self.wall
        face = wall["half_thickness_m"] + self.ee_radius
        lane = 0.5 * wall["door_width_m"] - self.ee_radius
        doors = torch.tensor(wall["doors_x_m"], dtype=new.dtype, device=new.device)
        # each door's lane, its bounds rounded once from double as the env computes them (ties at a jamb agree)
        lane_low, lane_high = (torch.tensor([door + side * lane for door in wall["doors_x_m"]], dtype=new.dtype,
                                            device=new.device) for side in (-1.0, 1.0))

        def nearest_door(x: torch.Tensor) -> torch.Tensor:
            return (x[:, None] - doors).abs().argmin(-1)

        def blocked(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
            return ((y - wall["y_m"]).abs() < face) & ((x - doors[nearest_door(x)]).abs() > lane)

        door = nearest_door(old[:, 0])  # sliding along the face: stopped at the jambs of the door it is in
        x = torch.where(blocked(new[:, 0], old[:, 1]), torch.minimum(torch.maximum(new[:, 0], lane_low[door]), lane_high[door]), new[:, 0])
        at_face = torch.where(old[:, 1] < wall["y_m"], wall["y_m"] - face, wall["y_m"] + face)
        y = torch.where(blocked(x, new[:, 1]), at_face, new[:, 1])
        return torch.stack([x, y, new[:, 2]], dim=1)

    def rollout(
        self, ee0: torch.Tensor, block0: torch.Tensor | None, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """ee0 [3], block0 [3] | None, actions [N, H, A] -> ee [N, H, 3], block [N, H, 3] | None."""
        n, horizon, _ = actions.shape
        ee = ee0.expand(n, 3)
        block = block0.expand(n, 3) if block0 is not None else None
        ees, blocks = [], []
        for t in range(horizon):
            target = torch.minimum(torch.maximum(ee + self.max_step * actions[:, t, :3], self.low), self.high)
            if self.wall is not None:
                target = self.stop_at_wall(ee, target)
            if block is not None:
                start = ee
                for s in range(1, self.contact.substeps + 1):
                    block = self.push(start + (target - start) * (s / self.contact.substeps), block)
                blocks.append(block)
            ee = target
            ees.append(ee)
        return torch.stack(ees, 1), (torch.stack(blocks, 1) if block is not None else None)


class ManualMPC:
    """CEM over `TabletopModel` with the task's hand-engineered cost (a StatePlanner)."""

    name = "mpc"
    reads_state = True

    def __init__(self, cfg: PlannerConfig, dynamics: Mapping[str, Any]) -> None:
        self.cfg = cfg.mpc
        self.device = torch.device("cpu" if cfg.device == "auto" else cfg.device)
        self.model = TabletopModel(dynamics, cfg.mpc, self.device)
        self.push_height = float(dynamics["table_height_m"]) + float(dynamics["block_half_size_m"])
        self.cem = CEM(cfg.mpc.cem, action_dim=ACTION_DIM, device=self.device)
        self.batch_cem = BatchCEM(cfg.mpc.cem, action_dim=ACTION_DIM, device=self.device)  # several episodes

    def reset(self, seed: int) -> None:
        self.cem.reset(seed)

    def reset_batch(self, seeds: list[int]) -> None:
        self.batch_cem.reset(seeds)

    def cost(self, sim_state: Mapping[str, np.ndarray]):
        """fn(actions [N, H, A]) -> cost [N] under the analytical model from this state."""
        as_tensor = lambda key: torch.as_tensor(np.asarray(sim_state[key]), dtype=torch.float32, device=self.device)  # noqa: E731
        ee0, target = as_tensor("ee_pos"), as_tensor("target_pos")
        if self.model.task == "reach":
            return lambda actions: reach_cost(self.model.rollout(ee0, None, actions)[0], target, actions, self.cfg.reach)
        if self.model.wall is not None:
            wall = self.model.wall
            return lambda actions: wall_cost(self.model.rollout(ee0, None, actions)[0], target, actions, self.cfg.reach, wall)
        block0 = as_tensor("block_pos")

        def cost(actions: torch.Tensor) -> torch.Tensor:
            ee, block = self.model.rollout(ee0, block0, actions)
            return push_cost(ee, block, target, actions, self.cfg.push, self.model.contact_radius, self.push_height)

        return cost

    def act_on_state(self, sim_state: Mapping[str, np.ndarray]) -> np.ndarray:
        cost = self.cost(sim_state)
        return self.cem.plan(lambda actions: -cost(actions))[0].cpu().numpy().astype(np.float32)

    def act_on_states(self, sim_states: list[Mapping[str, np.ndarray]], rows: list[int]) -> np.ndarray:
        """`act_on_state` for the batch's live `rows` [R, A]: one CEM step for all, each row's candidates costed
        from its own state (the costs take one target, so row by row)."""
        costs = [self.cost(state) for state in sim_states]

        def score(actions: torch.Tensor) -> torch.Tensor:  # [R, N, H, A] -> [R, N]
            return -torch.stack([cost(row) for cost, row in zip(costs, actions)])

        return self.batch_cem.plan(score, rows)[:, 0].cpu().numpy().astype(np.float32)
