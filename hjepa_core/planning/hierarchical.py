"""Hierarchical planner (paper Algorithm 1), replanning every step.

1-3. encode the current observation z1 = f1(o_t) (online encoder) and the goal z1_g = f1_target(o_g) (EMA
     target encoder); lift both to the upper levels, z_l = f_l(... f2(z1)) (the goal through the target
     lifts, as training embeds goals).
4.   each upper level l proposes its coarse sub-goal s_l = g_l(z_l, z_l_goal) (Eq. 7), the latent of the
     observation K_l env steps on (K_2 = K, K_3 = K^2). With `planner.level2: plan` level 2 plans s_2
     instead: level-2 CEM over macro-action sequences, the first state of the best rollout
     (`hjepa_core.planning.level2`).
5-10. CEM over level-1 action sequences: the level-1 predictor rolls candidates out conditioned on the
     level-2 sub-goal s_2 (its sub-goal token c1, Eq. 6).
8.   Score (Algorithm 1 leaves it open; the same sub-goal space as `hjepa_core.models.hjepa`): the
     predicted level-1 latent at t+K is lifted through the target f2 and compared with s_2 in level-2 space
     by Eq. 14. We map the rollout up rather than decode the sub-goal down: f2 is trained and needs no extra
     head, and s_2 is trained to be exactly the lifted target latent at t+K. `objective.subgoal_score =
     "horizon"` compares every step of the rollout instead. With three levels the level-3 view of the
     rollout at t + min(K^2, H) is compared with s_3 too: both views are concatenated, so the per-dimension
     distance averages over both levels' coordinates.
     Algorithm 1 leaves the score open ("with respect to a sub-goal or final goal"): both, by default;
     `objective.final_goal_weight` weighs the flat planner's term, the level-1 rollout's distance to the
     final goal over the whole horizon. That term corrects a wrong sub-goal, and it is greedy: where the
     way to the goal first leads away from it (the Wall task), it leads into the wall, and 0 scores
     against the sub-goal alone (docs/results.md, "Planning in the world model").
11.  Return the first action of the best sequence.
"""

from __future__ import annotations

import torch

from hjepa_core.planning.latent import LatentPlanner, RolloutScore, per_candidate, per_row
from hjepa_core.planning.level2 import Level2Planner
from hjepa_core.planning.objective import discounted_distance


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
        horizon = cfg.cem.horizon
        # The rollout step (0-based) at which each upper level's sub-goal is due, within the horizon.
        self.due_steps = tuple(min(stride, horizon) - 1 for stride in model.strides)

    @torch.inference_mode()
    def reset(self, goal, seed: int) -> None:
        super().reset(goal, seed)
        # Algorithm 1 line 3, once per episode: the goal does not move.
        self.goal_up = [self.model.lift(self.goal_z1, level, target=True) for level in self.upper_levels]
        if self.level2 is not None:
            self.level2.reset(seed)

    @torch.inference_mode()
    def reset_batch(self, goals, seeds: list[int]) -> None:
        super().reset_batch(goals, seeds)
        self.goals_up = [self.per_goal(lambda g: self.model.lift(g, level, target=True)) for level in self.upper_levels]
        if self.level2 is not None:
            self.level2.reset_batch(seeds)

    def subgoals(self, z1: torch.Tensor, rows: list[int] | None = None) -> list[torch.Tensor]:
        """Algorithm 1 line 4 at every upper level: [s_2, ..., s_L], each [1, D_l] (or [R, D_l] for the batch's
        live `rows`). Level 2's is planned (`planner.level2: plan`, `hjepa_core.planning.level2`) or predicted
        by Eq. 7; higher levels' by Eq. 7."""
        model = self.model
        if rows is not None:  # the batch's live rows, each computed on its own (`per_row`)
            goal_up = [goal[rows] for goal in self.goals_up]
            subgoals = [per_row(lambda z, g: self.upper_subgoal(z, g, level), z1, goal)
                        for level, goal in zip(self.upper_levels[1:], goal_up[1:])]
            if self.level2 is None:
                first = per_row(lambda z, g: self.upper_subgoal(z, g, 2), z1, goal_up[0])
            else:
                first = self.level2.plan_batch(per_row(lambda z: model.lift(z, 2), z1), goal_up[0], rows)
            return [first, *subgoals]
        subgoals = [
            model.propose_subgoal(model.lift(z1, level), goal, level=level)
            for level, goal in zip(self.upper_levels[1:], self.goal_up[1:])
        ]
        z2 = model.lift(z1, 2)
        first = self.level2.plan(z2, self.goal_up[0]) if self.level2 else model.propose_subgoal(z2, self.goal_up[0], 2)
        return [first, *subgoals]

    def upper_subgoal(self, z1: torch.Tensor, goal: torch.Tensor, level: int) -> torch.Tensor:
        """Eq. 7 at `level` from z1 [1, D1] toward the lifted goal [1, D_level]."""
        return self.model.propose_subgoal(self.model.lift(z1, level), goal, level=level)

    def lifted_rollout(self, latents: torch.Tensor) -> torch.Tensor:
        """The rollout [N, H, D1] seen from the upper levels: [N, 1, D2 (+D3)] at the due steps, or [N, H, ...]."""
        views = []
        for level, due in zip(self.upper_levels, self.due_steps):
            chosen = latents if self.cfg.objective.subgoal_score == "horizon" else latents[:, due : due + 1]
            views.append(self.model.lift(chosen, level, target=True))
        return torch.cat(views, -1)

    def scorer(self, z1: torch.Tensor) -> tuple[torch.Tensor, RolloutScore]:
        subgoals = self.subgoals(z1)
        self.last_subgoal = subgoals[0]
        return subgoals[0], self.subgoal_score(torch.cat(subgoals, -1), self.goal_z1)

    def batch_scorer(self, z1: torch.Tensor, rows: list[int]) -> tuple[torch.Tensor, RolloutScore]:
        subgoals = self.subgoals(z1, rows)
        self.last_subgoals = subgoals[0]
        return subgoals[0], self.subgoal_score(torch.cat(subgoals, -1), self.goals_z1[rows])

    def subgoal_score(self, target: torch.Tensor, goal: torch.Tensor) -> RolloutScore:
        """Step 8's score of rollouts [R*N, H, D1] toward each episode's sub-goals `target` [R, D] and final
        `goal` [R, D1] (R = 1: one episode)."""
        weight, cfg = self.cfg.objective.final_goal_weight, self.cfg.objective

        def score(latents: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
            j = self.objective(self.lifted_rollout(latents), per_candidate(target, latents), actions)
            return j - weight * discounted_distance(latents, per_candidate(goal, latents), cfg) if weight else j

        return score
