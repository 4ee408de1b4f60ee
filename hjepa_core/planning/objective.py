"""The latent planning objective (paper Eq. 14) and the latent distance it uses."""

from __future__ import annotations

import torch

from hjepa_core.configs.planner import ObjectiveConfig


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
