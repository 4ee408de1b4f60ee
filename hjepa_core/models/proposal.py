"""The action proposal pi(z¹_t, c¹) -> a_t: the "short action proposal" of the paper's low-level context (§V-C).

A goal-conditioned policy on the world model's latents, fitted after the last training step by hindsight
behaviour cloning on the frozen latents (`hjepa_core.training.proposal`): the action a_t that the data
took at z¹_t, given the sub-goal token c¹ of a later observation of the same trajectory. It reads the
latent and never shapes it: the world model is the same with or without it, and a poor proposal cannot
harm the energy (though, as CEM's prior, it can harm the plan: docs/results.md#action-proposal).

Why it exists (docs/results.md#action-proposal): on Push the latent energy cannot see why the pusher should first
go around the block, so CEM heads straight for the goal pose and never pushes. The data's own actions
can: a policy cloned from them goes behind the block and pushes. Planning uses the proposal as a prior
(`hjepa_core.planning`): each step's CEM starts from the proposal rolled out in the world model, and
Eq. 14's action term measures each action's distance from the proposal at its predicted state.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

WIDTH_RATIO = 4  # hidden width over the predictor width: the policy needs more room than one MLP block


class ActionProposal(nn.Module):
    """Two hidden layers on [z¹, c¹]; tanh keeps the proposal inside the env's action box [-1, 1]."""

    def __init__(self, latent_dim: int, token_dim: int, predictor_dim: int, action_dim: int) -> None:
        super().__init__()
        hidden = WIDTH_RATIO * predictor_dim
        self.net = nn.Sequential(
            nn.Linear(latent_dim + token_dim, hidden), nn.GELU(),
            nn.Linear(hidden, hidden), nn.GELU(),
            nn.Linear(hidden, action_dim), nn.Tanh(),
        )

    def forward(self, z1: Tensor, token: Tensor) -> Tensor:
        """z1 [..., D1], token [..., Dc] (broadcast over the leading dims) -> a [..., A]."""
        token = token.expand(*z1.shape[:-1], token.shape[-1])
        return self.net(torch.cat([z1, token], dim=-1))
