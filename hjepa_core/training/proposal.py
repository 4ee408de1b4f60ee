"""Fitting the action proposal pi(z¹_t, c¹) -> a_t (`hjepa_core.models.proposal`) after the world model.

Hindsight behaviour cloning on frozen latents. Every observation of the training data is encoded once by
the trained model: the online z¹_t (what planning encodes) and the goal token c¹ of each observation (its
EMA-target latent lifted to level 2, how planning embeds goals; the level-1 latent for a one-level model).
Each sample is a step t of a trajectory, a goal index g drawn uniformly from (t, T] on the same
trajectory, and the action the data took at t: pi learns to take, from z¹_t, the step that the data
took toward wherever it went next (goal-conditioned supervised learning with hindsight relabelling).

Why after training and not inside Eq. 12 (docs/results.md#action-proposal): a head trained jointly at the world
model's learning rate on moving latents reached 25 % on Push validation episodes, the same head fitted
on the final latents 95-100 %. The world model's weights are never touched here.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from hjepa_core.configs.train import ProposalFitConfig
from hjepa_core.models.hjepa import HJEPA
from hjepa_core.training.objective import observation_key

ENCODE_CHUNK = 512  # observations per forward pass when encoding the dataset


@torch.no_grad()
def encode_dataset(model: HJEPA, dataset: Any, device: torch.device) -> tuple[Tensor, Tensor, Tensor]:
    """Every trajectory's latents z¹ [N, T+1, D1], goal tokens [N, T+1, Dc] and actions [N, T, A]."""
    key, k = observation_key(model), model.frame_stack
    latents, tokens, actions = [], [], []
    for i in range(len(dataset)):
        trajectory = dataset.trajectory(i)
        steps = trajectory["proprio"].shape[0]
        # the k-stack ending at each index, the first frame repeated before the start (how an episode begins)
        index = (np.arange(steps)[:, None] + np.arange(1 - k, 1)).clip(min=0)
        z, c = [], []
        for chunk in np.array_split(index, max(1, steps // ENCODE_CHUNK + 1)):
            obs = {name: torch.from_numpy(trajectory[name][chunk]).to(device) for name in (key, "proprio")}
            z.append(model.encode(obs))
            goal = model.encode_goal(obs)
            c.append(model.lift(goal, 2, target=True) if model.levels >= 2 else goal)
        latents.append(torch.cat(z))
        tokens.append(torch.cat(c))
        actions.append(torch.from_numpy(trajectory["actions"]).to(device))
    return torch.stack(latents), torch.stack(tokens), torch.stack(actions)


def fit_proposal(model: HJEPA, dataset: Any, cfg: ProposalFitConfig, seed: int, steps: int) -> dict[str, float]:
    """Fit `model.action_proposal` in place for `steps` steps (module doc); returns its last loss and the
    mean squared error of always proposing the data's mean action (what a proposal that learned nothing
    would reach)."""
    device = next(model.parameters()).device
    was_training = model.training
    model.eval()
    latents, tokens, actions = encode_dataset(model, dataset, device)
    n, horizon = actions.shape[:2]  # trajectories, actions per trajectory (T)
    generator = torch.Generator(device=device).manual_seed(seed)
    policy = model.action_proposal
    policy.train()
    optimizer = torch.optim.AdamW(policy.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    loss = torch.tensor(float("nan"))
    for _ in range(steps):
        trajectory = torch.randint(n, (cfg.batch_size,), generator=generator, device=device)
        t = torch.randint(horizon, (cfg.batch_size,), generator=generator, device=device)
        # g uniform over (t, T]: t + 1 + floor(u * (T - t))
        u = torch.rand(cfg.batch_size, generator=generator, device=device)
        g = t + 1 + (u * (horizon - t)).long().clamp(max=horizon - t - 1)
        z = latents[trajectory, t]
        noise = torch.randn(z.shape, generator=generator, device=device)
        proposed = policy(z + cfg.input_noise * noise, tokens[trajectory, g])
        loss = (proposed - actions[trajectory, t]).pow(2).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    model.train(was_training)
    baseline = (actions - actions.mean((0, 1))).pow(2).mean()
    return {"proposal_loss": float(loss.detach()), "proposal_loss_mean_action": float(baseline)}
