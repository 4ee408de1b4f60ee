"""How a plan is scored: everything a learned planner's CEM maximises, at both levels (paper Eq. 14).

Level 1, `plan_score`: a planner supplies only its targets (`PlanTargets`: where it stands, level 1's
conditioning token, the final goal and, hierarchical, the sub-goals) and this module builds all of J from
them. Each candidate sequence of H actions is rolled out by the level-1 predictor from z¹_t and scored

    J = - sum_tau gamma^tau d(view(ẑ_tau), target)   Eq. 14's distance: flat, the rollout toward the final
                                                     goal z¹_g; hierarchical, the rollout seen from the upper
                                                     levels (`upper_view`) toward the sub-goals s², (s³)
        - lambda_a sum_tau ||a_tau||^2               Eq. 14's action penalty
        - w_final sum_tau gamma^tau d(ẑ_tau, z¹_g)   hierarchical only: the flat planner's term, toward the
                                                     final goal (`objective.final_goal_weight`)
        - lambda_pi sum_tau ||a_tau - pi(ẑ_tau, c)||^2  with an action proposal: its prior (`proposal_weight`)

Level 2, `level2_score` (`planner.level2: plan`): a sequence of macro-actions rolled out by the level-2
predictor from z²_t, scored by its distance to the lifted goal z²_g after the last macro-action and along
the way.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from hjepa_core.configs.planner import Level2PlanConfig, ObjectiveConfig


def latent_distance(z: torch.Tensor, goal: torch.Tensor, kind: str) -> torch.Tensor:
    """Distance over the last dimension, normalised per latent dimension so that lambda_a means the same
    at every latent size: `l1` = mean |z - g| (V-JEPA 2-AC's energy), `l2` = root mean square of z - g."""
    diff = z - goal
    if kind == "l1":
        return diff.abs().mean(-1)
    if kind == "l2":
        return diff.pow(2).mean(-1).sqrt()
    raise ValueError(f"distance must be 'l1' or 'l2', got {kind!r}")


def planning_objective(
    latents: torch.Tensor, goal: torch.Tensor, actions: torch.Tensor, cfg: ObjectiveConfig
) -> torch.Tensor:
    """Eq. 14: J(a_{t:t+H-1}) = -sum_tau gamma^(tau-t) d(z_tau, z_goal) - lambda_a sum_tau ||a_tau||^2.

    The equation as printed scores the bare latent z_tau and omits the goal; this implements its evident
    intent (the text: rollouts are scored "with respect to a sub-goal or final goal"), the discounted
    distance of each predicted latent to the (sub-)goal embedding.

    latents [N, H, D] (predicted z for t+1 ... t+H), goal [D] or [N, D], actions [N, H, A] -> J [N].
    """
    return -discounted_distance(latents, goal, cfg) - cfg.action_penalty * actions.pow(2).sum(-1).sum(-1)


def discounted_distance(latents: torch.Tensor, goal: torch.Tensor, cfg: ObjectiveConfig) -> torch.Tensor:
    """Eq. 14's distance term, sum_tau gamma^(tau-t) d(z_tau, z_goal): latents [N, H, D], goal [D] or [N, D] -> [N]."""
    goal = goal.reshape(-1, 1, goal.shape[-1]) if goal.dim() == 2 else goal
    horizon = latents.shape[1]
    weights = cfg.discount ** torch.arange(horizon, device=latents.device, dtype=latents.dtype)
    return (latent_distance(latents, goal, cfg.distance) * weights).sum(-1)


def proposal_deviation(actions: torch.Tensor, proposed: torch.Tensor) -> torch.Tensor:
    """The prior term beside Eq. 14: sum_tau ||a_tau - pi(z_tau, c)||^2, Eq. 14's action penalty measured
    from the action proposal instead of from zero. actions, proposed [N, H, A] -> [N]."""
    return (actions - proposed).pow(2).sum(-1).sum(-1)


@dataclass(frozen=True)
class PlanTargets:
    """What one planning step aims at, one row per episode [R, ...]: all a planner supplies to `plan_score`."""

    z1: torch.Tensor  # z¹_t, the encoded history [R, D1]
    token: torch.Tensor | None  # level 1's conditioning c¹ [R, Dc]: the lifted final goal (flat) or s² (hierarchical)
    goal: torch.Tensor  # z¹_g, the final goal's embedding [R, D1]
    subgoals: tuple[torch.Tensor, ...] | None = None  # s², (s³): [R, D_l] each (Algorithm 1 line 4); None: flat

    @property
    def subgoal(self) -> torch.Tensor | None:
        """The level-2 sub-goal handed to level 1 [R, D2], if any."""
        return self.subgoals[0] if self.subgoals else None

    def per_candidate(self, n: int) -> PlanTargets:
        """Each row repeated for its n candidates, row-major like the candidates [R*n, ...] it is compared with."""

        def repeat(rows: torch.Tensor | None) -> torch.Tensor | None:
            return None if rows is None else rows.repeat_interleave(n, 0)

        subgoals = None if self.subgoals is None else tuple(repeat(s) for s in self.subgoals)
        return PlanTargets(repeat(self.z1), repeat(self.token), repeat(self.goal), subgoals)


def plan_score(model: Any, targets: PlanTargets, actions: torch.Tensor, cfg: ObjectiveConfig,
               proposal_weight: float = 0.0) -> torch.Tensor:
    """J (the module docstring) of candidates [M, H, A], each rolled out from its own row of `targets` (one
    per candidate, `PlanTargets.per_candidate`) -> [M], higher is better."""
    latents = model.rollout(targets.z1, actions, targets.token)  # ẑ_{t+1} ... ẑ_{t+H}
    if targets.subgoals is None:
        j = planning_objective(latents, targets.goal, actions, cfg)
    else:
        view = upper_view(model, latents, cfg.subgoal_score)
        j = planning_objective(view, torch.cat(targets.subgoals, -1), actions, cfg)
        if cfg.final_goal_weight:
            j = j - cfg.final_goal_weight * discounted_distance(latents, targets.goal, cfg)
    if proposal_weight:
        states = torch.cat([targets.z1[:, None], latents[:, :-1]], dim=1)  # ẑ_t … ẑ_{t+H-1}
        j = j - proposal_weight * proposal_deviation(actions, model.propose_action(states, targets.token[:, None]))
    return j


def upper_view(model: Any, latents: torch.Tensor, subgoal_score: str) -> torch.Tensor:
    """A level-1 rollout [N, H, D1] seen from the upper levels (Algorithm 1 line 8), to compare with s², (s³):
    the predicted latent at the step each level's sub-goal is due, t + min(K_l, H), lifted through the target
    lifts (s_l is trained to be exactly the lifted target latent K_l steps on), [N, 1, D2 (+D3)]; with
    `subgoal_score="horizon"` every step's, [N, H, D2 (+D3)]. Concatenated levels make the per-dimension
    distance an average over both levels' coordinates."""
    horizon = latents.shape[1]
    views = []
    for level, stride in zip(range(2, model.levels + 1), model.strides):
        due = min(stride, horizon) - 1
        chosen = latents if subgoal_score == "horizon" else latents[:, due : due + 1]
        views.append(model.lift(chosen, level, target=True))
    return torch.cat(views, -1)


def level2_score(rollout: torch.Tensor, goal2: torch.Tensor, cfg: Level2PlanConfig, objective: ObjectiveConfig) -> torch.Tensor:
    """J² of level-2 rollouts [N, H, D2] (ẑ²_{t+K} ... ẑ²_{t+HK}) toward the lifted goal z²_g [1 or N, D2] -> [N]:

        J² = -w_final d(ẑ²_{t+HK}, z²_g) - w_path sum_j gamma^(j-1) d(ẑ²_{t+jK}, z²_g)

    (`final_weight`, `path_weight`), d the objective's latent distance."""
    final = latent_distance(rollout[:, -1], goal2, objective.distance)
    path = discounted_distance(rollout, goal2, objective) if cfg.path_weight else 0.0
    return -(cfg.final_weight * final + cfg.path_weight * path)
