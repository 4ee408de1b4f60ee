"""The H-JEPA training objective (paper §III-C, Eq. 9-12), one function per equation.

Normalisation. Eq. 10 and 11 are printed as plain sums over dimensions. We divide both by the latent
size d, as VICReg does, so the weights λ keep their meaning across latent sizes and VICReg's
25 / 25 / 1 (prediction / variance / covariance, `hjepa_core.configs.train`) carry over unchanged.
Embeddings are [N, d] with the batch (and time) along the first axis. The batch statistics are
computed in float32 with autocast off, so mixed-precision training does not round them.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor


def _full_precision(z: Tensor) -> Tensor:
    """float32 at least (float64 stays float64)."""
    return z.to(torch.promote_types(z.dtype, torch.float32))


def prediction_loss(predicted: Tensor, target: Tensor, beta: float = 1.0) -> Tensor:
    """Eq. 9: SmoothL1 between predicted latents and stop-gradient targets, averaged over elements.

    L_pred = SmoothL1(ẑ, sg(z)); `beta` is SmoothL1's switch point from quadratic to linear."""
    return F.smooth_l1_loss(predicted, target.detach(), beta=beta)


def variance_loss(z: Tensor, gamma: float = 1.0, eps: float = 1e-4) -> Tensor:
    """Eq. 10: L_var = (1/d) Σ_j max(0, γ − σ_j), σ_j = sqrt(Var(z_{:, j}) + eps) over the batch.

    The hinge holds each dimension's spread across samples at γ; eps keeps the square root
    differentiable at zero variance (a fully collapsed batch still gets almost no gradient, which is
    why the term must be on from the first step)."""
    with torch.autocast(z.device.type, enabled=False):
        std = torch.sqrt(_full_precision(z).var(dim=0) + eps)
        return F.relu(gamma - std).mean()


def covariance_loss(z: Tensor) -> Tensor:
    """Eq. 11: L_cov = (1/d) Σ_{i≠j} Cov(z)_{ij}², with the sample covariance over the batch.

    Decorrelates dimensions so that information spreads over all of them."""
    n, d = z.shape
    with torch.autocast(z.device.type, enabled=False):
        z = _full_precision(z)
        centred = z - z.mean(dim=0)
        cov = centred.T @ centred / (n - 1)
        off_diagonal = cov - torch.diag(torch.diagonal(cov))
        return off_diagonal.pow(2).sum() / d


def inverse_dynamics_loss(predicted: Tensor, actions: Tensor) -> Tensor:
    """Auxiliary (not in the paper): mean squared error of the actions inferred from (z_t, z_{t+1})."""
    return F.mse_loss(predicted, actions.detach())


def total_loss(
    prediction_terms: Sequence[Tensor],
    lambda_pred: Sequence[float],
    variance: Tensor,
    lambda_var: float,
    covariance: Tensor,
    lambda_cov: float,
) -> Tensor:
    """Eq. 12: L = Σ_i λ_pred,i L_pred,i + λ_var L_var + λ_cov L_cov.

    The paper sums one prediction term per level; we pass every prediction term with its own weight
    (level 1's one-step teacher-forced and multi-step rollout terms, then one per upper level)."""
    if len(prediction_terms) != len(lambda_pred):
        raise ValueError(f"lambda_pred: {len(lambda_pred)} weights for {len(prediction_terms)} prediction terms")
    loss = lambda_var * variance + lambda_cov * covariance
    for weight, term in zip(lambda_pred, prediction_terms):
        loss = loss + weight * term
    return loss
