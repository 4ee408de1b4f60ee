"""How well the law fits and predicts: R^2, residuals, leave-one-out error, predictions with intervals."""

from __future__ import annotations

import numpy as np

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling.bootstrap import percentile_interval
from hjepa_core.scaling.objectives import fit_reweighted
from hjepa_core.scaling.solver import PointFit, Problem
from hjepa_core.scaling.law import power_law_sum


def weighted_r2(y: np.ndarray, fitted: np.ndarray, weights: np.ndarray) -> float:
    """1 - SS_res / SS_tot, both weighted like the fit (equal weights: the ordinary R^2)."""
    mean = np.average(y, weights=weights)
    ss_tot = float(np.sum(weights * (y - mean) ** 2))
    ss_res = float(np.sum(weights * (y - fitted) ** 2))
    return 1.0 - ss_res / ss_tot if ss_tot > 0 else float("nan")


def evaluate_params(x: np.ndarray, params: np.ndarray) -> np.ndarray:
    """The law at x (m, k) for parameter vectors (epsilon, a, alpha) of shape (P,) or (B, P)."""
    k = x.shape[1]
    return power_law_sum(x, params[..., 0], params[..., 1 : 1 + k], params[..., 1 + k :])


def leave_one_out(problem: Problem, point: PointFit, config: ScalingFitConfig) -> tuple[np.ndarray, np.ndarray]:
    """Refit without each run and predict it: (held-out predictions (n,), refit converged (n,)).

    Each refit is the same procedure as a bootstrap refit, with the left-out run's weight set to 0.
    """
    n = problem.y.shape[0]
    refits = fit_reweighted(problem, 1.0 - np.eye(n), point, config)
    own = np.exp(-refits.alpha * problem.log_x)  # row i's features under refit i's exponents
    return refits.theta[:, 0] + np.sum(refits.theta[:, 1:] * own, axis=1), refits.converged


def predict_with_interval(
    x: np.ndarray, params: np.ndarray, samples: np.ndarray | None, confidence: float
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Point prediction at x (m, k) and, from bootstrap parameter samples (B, P), its percentile interval.

    The interval is for the expected target at x (the law's value), not for one future run's noisy
    outcome.
    """
    value = evaluate_params(x, params)
    if samples is None or samples.shape[0] == 0:
        return value, None, None
    lo, hi = percentile_interval(evaluate_params(x, samples), confidence)
    return value, lo, hi
