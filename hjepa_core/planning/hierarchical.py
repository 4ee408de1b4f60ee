"""Hierarchical planner (paper Algorithm 1), replanning every step.

1.    Encode the current observation, z¹_t = f¹(o_t) (online encoder).
2-3.  Encode the goal, z¹_g = f¹_target(o_g) (EMA target encoder), and lift it to every upper level,
      z^l_g = f^l(... f²(z¹_g)) (target lifts, as training embeds goals); once per episode.
4.    Each upper level l gives its sub-goal s^l, the latent K_l env steps on (K_2 = K, K_3 = K²): by Eq. 7,
      s^l = g^l(z^l_t, z^l_g); or, at level 2 with `planner.level2: plan`, by level-2 CEM over macro-action
      sequences, the first predicted state of the best one (`hjepa_core.planning.level2`).
5-10. CEM over level-1 action sequences, rolled out by the level-1 predictor conditioned on s² (its token c¹,
      Eq. 6) and scored toward the sub-goals and the final goal (line 8: `hjepa_core.planning.objective`).
11.   Return the first action of the best sequence.
"""

from __future__ import annotations

import torch

from hjepa_core.planning.latent import LatentPlanner, live, per_row
from hjepa_core.planning.level2 import Level2Planner
from hjepa_core.planning.objective import PlanTargets


class HierarchicalPlanner(LatentPlanner):
    name = "hierarchical"

    def __init__(self, cfg, model) -> None:
        if model.levels < 2:
            raise ValueError(
                f"planner.kind='hierarchical' needs a model with levels >= 2; this checkpoint has levels={model.levels}"
                " (use planner.kind='flat')"
            )
        super().__init__(cfg, model)
        self.level2 = Level2Planner(cfg.level2_plan, cfg.objective, model, self.device) if cfg.level2 == "plan" else None
        self.upper_levels = tuple(range(2, model.levels + 1))

    @torch.inference_mode()
    def reset(self, goal, seed: int) -> None:
        super().reset(goal, seed)
        if self.level2 is not None:
            self.level2.reset(seed)

    @torch.inference_mode()
    def reset_batch(self, goals, seeds: list[int]) -> None:
        super().reset_batch(goals, seeds)
        if self.level2 is not None:
            self.level2.reset_batch(seeds)

    def start_episodes(self, goals) -> None:
        super().start_episodes(goals)
        # Lines 2-3: z^l_g for l = 2 ... L, [B, D_l] each.
        self.goals_up = [per_row(lambda g: self.model.lift(g, level, target=True), self.goals_z1) for level in self.upper_levels]

    def targets(self, z1: torch.Tensor, rows: list[int] | None = None) -> PlanTargets:
        subgoals = self.subgoals(z1, rows)
        return PlanTargets(z1=z1, token=subgoals[0], goal=self.goals_z1[live(rows)], subgoals=tuple(subgoals))

    def subgoals(self, z1: torch.Tensor, rows: list[int] | None = None) -> list[torch.Tensor]:
        """Line 4 at every upper level, from z1 [R, D1] for the batch's live `rows` (None: the episode of `reset`):
        [s², ..., s^L], each [R, D_l], each row computed on its own (`per_row`)."""
        model, index = self.model, live(rows)
        goals = [goal[index] for goal in self.goals_up]
        higher = [per_row(lambda z, g: self.eq7_subgoal(z, g, level), z1, goal)
                  for level, goal in zip(self.upper_levels[1:], goals[1:])]
        if self.level2 is None:
            first = per_row(lambda z, g: self.eq7_subgoal(z, g, 2), z1, goals[0])
        elif rows is None:
            first = self.level2.plan(model.lift(z1, 2), goals[0])
        else:
            first = self.level2.plan_batch(per_row(lambda z: model.lift(z, 2), z1), goals[0], rows)
        return [first, *higher]

    def eq7_subgoal(self, z1: torch.Tensor, goal: torch.Tensor, level: int) -> torch.Tensor:
        """Eq. 7 at `level` from z1 [1, D1] toward the lifted goal [1, D_level]."""
        return self.model.propose_subgoal(self.model.lift(z1, level), goal, level=level)
