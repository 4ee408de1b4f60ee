"""Hand-engineered task costs of the manual baseline (paper §VII-C), on (predicted) end-effector and block
trajectories. The manual MPC evaluates them on its analytical model's predictions, the oracle on the true
simulator's, so the two differ only in the dynamics model.

Shapes: ee [N, H, 3], block [N, H, 3] (Push), target [3], actions [N, H, A] -> cost [N] (lower is better).
"""

from __future__ import annotations

import torch

from hjepa_core.configs.planner import PushCostConfig, ReachCostConfig

XY = slice(0, 2)


def _effort(actions: torch.Tensor) -> torch.Tensor:
    return actions.pow(2).sum(-1).sum(-1)


def reach_cost(ee: torch.Tensor, target: torch.Tensor, actions: torch.Tensor, cfg: ReachCostConfig) -> torch.Tensor:
    """Sum over the horizon of the end-effector-to-target distance, extra weight on the last step."""
    distance = (ee - target).norm(dim=-1)  # [N, H]
    return cfg.distance_weight * distance.sum(-1) + cfg.terminal_weight * distance[:, -1] + cfg.action_weight * _effort(actions)


def wall_cost(
    ee: torch.Tensor, target: torch.Tensor, actions: torch.Tensor, cfg: ReachCostConfig, wall: dict
) -> torch.Tensor:
    """Reach's cost with the distance measured the way round the wall: from the wrong side of the wall, the
    distance to a door's centre plus the door's distance to the target, through the door that makes it
    shortest. The shaping a hand-tuned planner needs here: the straight-line distance leads it into the wall."""
    doors = torch.as_tensor(wall["doors_x_m"], dtype=ee.dtype, device=ee.device)  # [M]
    door = torch.stack(torch.broadcast_tensors(doors, torch.full_like(doors, wall["y_m"]), ee[..., 2, None]), -1)  # [N, H, M, 3]
    across = (ee[..., 1] < wall["y_m"]) != (target[1] < wall["y_m"])
    around = ((ee[..., None, :] - door).norm(dim=-1) + (door - target).norm(dim=-1)).amin(-1)
    distance = torch.where(across, around, (ee - target).norm(dim=-1))  # [N, H]
    return cfg.distance_weight * distance.sum(-1) + cfg.terminal_weight * distance[:, -1] + cfg.action_weight * _effort(actions)


def pre_push_point(block_xy: torch.Tensor, target_xy: torch.Tensor, contact_radius_m: float, standoff_m: float) -> torch.Tensor:
    """Where the end-effector should be to push the block straight at the target: behind the block on the
    target-block line, just out of contact."""
    away = block_xy - target_xy
    direction = away / away.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    return block_xy + direction * (contact_radius_m + standoff_m)


def push_cost(
    ee: torch.Tensor,
    block: torch.Tensor,
    target: torch.Tensor,
    actions: torch.Tensor,
    cfg: PushCostConfig,
    contact_radius_m: float,
    push_height_m: float,
) -> torch.Tensor:
    """Block-to-goal distance (summed, extra weight on the last step) plus shaping that brings the
    end-effector to the pre-push point at pushing height. The shaping is what makes the cost "manual":
    without it a short-horizon planner never discovers that touching the block moves it."""
    block_distance = (block[..., XY] - target[XY]).norm(dim=-1)  # [N, H]
    behind = pre_push_point(block[..., XY], target[XY], contact_radius_m, cfg.standoff_m)
    approach = (ee[..., XY] - behind).norm(dim=-1)
    too_high = (ee[..., 2] - push_height_m).clamp_min(0.0)
    return (
        cfg.block_weight * block_distance.sum(-1)
        + cfg.terminal_weight * block_distance[:, -1]
        + cfg.approach_weight * approach.sum(-1)
        + cfg.height_weight * too_high.sum(-1)
        + cfg.action_weight * _effort(actions)
    )
