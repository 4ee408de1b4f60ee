"""Flat planner: level-1 CEM straight toward the final goal embedding (the paper's single-level planner).

Level 1 is conditioned on the final goal: the goal latent itself for a one-level model (its goal token),
the goal lifted to level 2 through the target lifts for a model with upper levels. That is the token the
training stage gives g1 by default (`hjepa_core.training.objective`: the lifted target latent of a hindsight
goal at or beyond t+K), so the final goal is in distribution. Each candidate is scored by Eq. 14 in level-1
space against the goal embedding, over the whole horizon (`hjepa_core.planning.objective.plan_score`).
"""

from __future__ import annotations

from typing import Any

import torch

from hjepa_core.planning.latent import LatentPlanner, live, per_row
from hjepa_core.planning.objective import PlanTargets


def final_goal_tokens(model: Any, goals_z1: torch.Tensor) -> torch.Tensor:
    """Level 1's token toward each final goal [B, Dc]: the goal latent (one level) or its target lift to level 2."""
    if model.levels == 1:
        return goals_z1
    return per_row(lambda goal: model.lift(goal, 2, target=True), goals_z1)


class FlatPlanner(LatentPlanner):
    name = "flat"

    def start_episodes(self, goals) -> None:
        super().start_episodes(goals)
        self.goal_tokens = final_goal_tokens(self.model, self.goals_z1)

    def targets(self, z1: torch.Tensor, rows: list[int] | None = None) -> PlanTargets:
        index = live(rows)
        return PlanTargets(z1=z1, token=self.goal_tokens[index], goal=self.goals_z1[index])
