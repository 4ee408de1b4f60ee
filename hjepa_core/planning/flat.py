"""Flat planner: level-1 CEM straight toward the final goal embedding (the paper's single-level planner).

Level 1 is conditioned on the final goal: the goal latent itself for a one-level model (its goal token),
the goal lifted to level 2 through the target lifts for a model with upper levels. That is the token the
training stage gives g1 by default (`hjepa_core.training.objective`: the lifted target latent of a hindsight
goal at or beyond t+K), so the final goal is in distribution. Each candidate is scored by Eq. 14 in level-1
space against the goal embedding, over the whole horizon.
"""

from __future__ import annotations

import torch

from hjepa_core.planning.latent import LatentPlanner, RolloutScore, per_candidate


class FlatPlanner(LatentPlanner):
    name = "flat"

    @torch.inference_mode()
    def reset(self, goal, seed: int) -> None:
        super().reset(goal, seed)
        levels = self.model.levels
        self.token = self.goal_z1 if levels == 1 else self.model.lift(self.goal_z1, 2, target=True)

    def scorer(self, z1: torch.Tensor) -> tuple[torch.Tensor, RolloutScore]:
        goal = self.goal_z1
        return self.token, lambda latents, actions: self.objective(latents, goal, actions)

    @torch.inference_mode()
    def reset_batch(self, goals, seeds: list[int]) -> None:
        super().reset_batch(goals, seeds)
        levels = self.model.levels
        self.tokens = self.goals_z1 if levels == 1 else self.per_goal(lambda g: self.model.lift(g, 2, target=True))

    def batch_scorer(self, z1: torch.Tensor, rows: list[int]) -> tuple[torch.Tensor, RolloutScore]:
        goals = self.goals_z1[rows]
        return self.tokens[rows], lambda latents, actions: self.objective(latents, per_candidate(goals, latents), actions)
