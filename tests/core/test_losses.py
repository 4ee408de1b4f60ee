"""Eq. 9-12 against direct reference computations (numpy, written out by hand)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hjepa_core.training.losses import covariance_loss, prediction_loss, total_loss, variance_loss


def embeddings(n: int = 64, d: int = 12, seed: int = 0, scale: float = 1.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    mixing = torch.randn(d, d, generator=g)  # correlated dimensions, so the covariance term is not ~0
    return (torch.randn(n, d, generator=g) @ mixing * scale).double()


@pytest.mark.parametrize("scale", [0.05, 1.0, 3.0])
def test_variance_loss_matches_reference(scale):
    z = embeddings(scale=scale)
    gamma, eps = 1.0, 1e-4
    x = z.numpy()
    std = np.sqrt(x.var(axis=0, ddof=1) + eps)
    reference = np.mean(np.maximum(0.0, gamma - std))
    assert variance_loss(z, gamma, eps).item() == pytest.approx(reference, rel=1e-10)


def test_variance_loss_is_zero_when_every_dimension_is_spread_and_gamma_when_collapsed():
    assert variance_loss(embeddings(scale=10.0), gamma=1.0).item() == 0.0
    collapsed = torch.ones(32, 8, dtype=torch.double)
    assert variance_loss(collapsed, gamma=1.0, eps=0.0).item() == pytest.approx(1.0)


def test_covariance_loss_matches_reference():
    z = embeddings()
    x = z.numpy()
    cov = np.cov(x, rowvar=False)
    d = x.shape[1]
    reference = (np.sum(cov**2) - np.sum(np.diag(cov) ** 2)) / d
    assert covariance_loss(z).item() == pytest.approx(reference, rel=1e-10)


def test_covariance_loss_is_near_zero_for_independent_dimensions_and_grows_with_correlation():
    independent = torch.randn(4000, 3, generator=torch.Generator().manual_seed(0), dtype=torch.double)
    assert covariance_loss(independent).item() < 1e-3
    correlated = independent.clone()
    correlated[:, 1] = correlated[:, 0]
    assert covariance_loss(correlated).item() == pytest.approx(2 / 3, rel=0.05)  # Cov_01 = Cov_10 ≈ 1, / d


def test_prediction_loss_is_smooth_l1_and_stops_the_target_gradient():
    predicted = torch.tensor([[0.2, -3.0], [1.5, 0.0]], requires_grad=True)
    target = torch.tensor([[0.0, 0.0], [0.0, 0.5]], requires_grad=True)
    beta = 1.0
    diff = (predicted - target).abs().detach().numpy()
    reference = np.where(diff < beta, 0.5 * diff**2 / beta, diff - 0.5 * beta).mean()
    loss = prediction_loss(predicted, target, beta)
    assert loss.item() == pytest.approx(reference)
    loss.backward()
    assert predicted.grad is not None and target.grad is None


def test_total_loss_weights_every_term():
    pred = [torch.tensor(0.5), torch.tensor(0.25), torch.tensor(2.0)]
    loss = total_loss(pred, [25.0, 10.0, 1.0], torch.tensor(0.3), 25.0, torch.tensor(4.0), 1.0)
    assert loss.item() == pytest.approx(25 * 0.5 + 10 * 0.25 + 2.0 + 25 * 0.3 + 4.0)
    with pytest.raises(ValueError, match="lambda_pred"):
        total_loss(pred, [1.0], torch.tensor(0.0), 1.0, torch.tensor(0.0), 1.0)
