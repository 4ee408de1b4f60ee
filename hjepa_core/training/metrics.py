"""Representation diagnostics logged from step 0 (§XIII-B: "collapse can look like success").

- RankMe (Garrido et al., 2023): exp of the entropy of the normalised singular values of an
  embedding matrix [N, d]; 1 for a rank-one (collapsed) batch, up to min(N, d) for a spread one.
- Per-dimension std across the batch: its mean and its minimum.
- Sensitivity of a prediction to one of its inputs: how far it moves when only that input changes,
  relative to how far the input moved. Goal sensitivity near 0 means the predictor ignores the goal
  (§XIII-A's failure mode); action sensitivity near 0 means rollouts ignore the actions, which leaves
  a planner nothing to choose between.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

RANKME_EPS = 1e-7  # Garrido et al.'s epsilon in the normalised singular values


@torch.no_grad()
def rankme(z: Tensor) -> float:
    """Effective rank of embeddings z [N, d]: exp(−Σ p_k log p_k), p = σ / Σσ + ε."""
    singular = torch.linalg.svdvals(z.float())
    p = singular / singular.sum().clamp_min(RANKME_EPS) + RANKME_EPS
    return float(torch.exp(-(p * torch.log(p)).sum()))


@torch.no_grad()
def dimension_std(z: Tensor) -> tuple[float, float]:
    """(mean, min) over dimensions of the std across the batch of z [N, d]."""
    std = z.float().std(dim=0)
    return float(std.mean()), float(std.min())


@torch.no_grad()
def sensitivity(predict: Callable[[Tensor], Tensor], inputs: Tensor) -> float:
    """E‖predict(x) − predict(x′)‖ / E‖x − x′‖ (norms over the last axis), where x′ is the input of
    another sample (the batch rolled by one) and everything else the predictor sees stays fixed."""
    other = inputs.roll(1, dims=0)
    moved = (predict(inputs) - predict(other)).norm(dim=-1).mean()
    return float(moved / (inputs - other).norm(dim=-1).mean().clamp_min(RANKME_EPS))
