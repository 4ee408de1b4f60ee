"""Colored sampling noise for CEM (iCEM): unit variance at every step, correlation along the horizon that
grows with beta, white noise unchanged at beta = 0, and CEM candidates that follow it."""

import pytest
import torch

from hjepa_core.configs.planner import CEMConfig
from hjepa_core.planning.cem import CEM
from hjepa_core.planning.noise import colored_noise

CPU = torch.device("cpu")


def lag_one_correlation(noise: torch.Tensor) -> float:
    first, second = noise[:, :-1].reshape(-1), noise[:, 1:].reshape(-1)
    return float(torch.corrcoef(torch.stack([first, second]))[0, 1])


@pytest.mark.parametrize("horizon", [7, 8, 16])
@pytest.mark.parametrize("beta", [1.0, 2.0, 3.0])
def test_every_step_has_unit_variance(horizon, beta):
    noise = colored_noise((20_000, horizon, 3), beta, torch.Generator().manual_seed(0), CPU)
    assert noise.shape == (20_000, horizon, 3)
    variance = noise.var(0)
    assert (variance - 1.0).abs().max() < 0.06  # 20,000 draws: the std error of a variance is 0.01


def test_correlation_along_the_horizon_grows_with_beta():
    corr = [lag_one_correlation(colored_noise((5_000, 16, 2), beta, torch.Generator().manual_seed(1), CPU))
            for beta in (0.0, 1.0, 2.0, 3.0)]
    assert abs(corr[0]) < 0.05
    assert corr[0] < corr[1] < corr[2] < corr[3]
    assert corr[2] > 0.7


def test_action_dimensions_stay_independent():
    noise = colored_noise((20_000, 16, 2), 2.0, torch.Generator().manual_seed(2), CPU)
    assert abs(float(torch.corrcoef(torch.stack([noise[..., 0].reshape(-1), noise[..., 1].reshape(-1)]))[0, 1])) < 0.03


def test_beta_zero_is_the_papers_white_noise():
    """beta = 0 draws exactly what torch.randn draws, so every result measured before the option stands."""
    white = colored_noise((4, 8, 3), 0.0, torch.Generator().manual_seed(5), CPU)
    assert torch.equal(white, torch.randn((4, 8, 3), generator=torch.Generator().manual_seed(5)))


def test_cem_samples_smooth_candidates_with_colored_noise():
    def candidates(beta):
        cem = CEM(CEMConfig(samples=512, elites=4, horizon=16, action_norm_bound=None, noise_beta=beta), 3)
        cem.reset(0)
        return cem.sample(torch.zeros(16, 3), torch.full((16, 3), 0.3))

    step = lambda c: (c[:, 1:] - c[:, :-1]).abs().mean()  # noqa: E731
    assert step(candidates(2.0)) < 0.5 * step(candidates(0.0))
