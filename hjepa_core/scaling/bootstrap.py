"""Uncertainty by the bootstrap over runs: resample runs (rows) with replacement, refit each resample.

A run is the unit that was sampled (one trained model, one evaluation), so runs are resampled, never
individual episodes or metric points. Each resample is refitted with the same procedure as the data
(its own coarse global search plus a warm start, then refinement; see solver.py), and every parameter
gets a percentile interval from the refits.

A resample can be degenerate: drawing with replacement from few distinct factor settings can leave
fewer settings than parameters, so nothing pins the curve and the solver's matrices are singular.
Such resamples are skipped and counted (`BootstrapSamples.degenerate`) rather than failing the fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling.objectives import fit_reweighted
from hjepa_core.scaling.solver import PointFit, Problem, Solutions


@dataclass(frozen=True)
class BootstrapSamples:
    params: np.ndarray  # (B, 1 + 2k): epsilon, a_i, alpha_i in the table's units
    converged: np.ndarray  # (B,) bool
    degenerate: int = 0  # resamples skipped: too few distinct settings, or a singular refit


def resample_counts(n_runs: int, n_resamples: int, rng: np.random.Generator) -> np.ndarray:
    """How often each run is drawn in each resample of n_runs draws with replacement: (B, n_runs)."""
    return rng.multinomial(n_runs, np.full(n_runs, 1.0 / n_runs), size=n_resamples).astype(float)


def bootstrap_params(
    problem: Problem, point: PointFit, config: ScalingFitConfig, rng: np.random.Generator
) -> BootstrapSamples:
    """Refit config.n_bootstrap resamples of the runs; parameters of every refit."""
    counts = resample_counts(problem.y.shape[0], config.n_bootstrap, rng)
    counts = counts[~_too_few_settings(problem, counts)]
    refits = _refit(problem, counts, point, config)
    params = problem.original_params(refits.theta, refits.alpha)
    finite = np.isfinite(params).all(axis=1)
    return BootstrapSamples(params[finite], refits.converged[finite], config.n_bootstrap - int(finite.sum()))


def _too_few_settings(problem: Problem, counts: np.ndarray) -> np.ndarray:
    """(B,) bool: resamples with fewer distinct factor settings than parameters (the input rule)."""
    n_params = 1 + 2 * problem.n_factors
    return np.array([np.unique(problem.log_x[row > 0], axis=0).shape[0] < n_params for row in counts], bool)


def _refit(problem: Problem, counts: np.ndarray, point: PointFit, config: ScalingFitConfig) -> Solutions:
    """All resamples in one batch; if a singular matrix stops the batch, one at a time, dropping
    those that fail (a dropped resample is counted as degenerate by the caller)."""
    try:
        return fit_reweighted(problem, counts, point, config)
    except np.linalg.LinAlgError:
        pass
    parts = []
    for row in counts:
        try:
            parts.append(fit_reweighted(problem, row[None], point, config))
        except np.linalg.LinAlgError:
            continue
    if not parts:
        k = problem.n_factors
        return Solutions(np.empty((0, k)), np.empty((0, 1 + k)), np.empty(0), np.empty(0, bool), np.empty(0, int))
    return Solutions.concat(parts)


def percentile_interval(samples: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """Equal-tailed percentile interval along axis 0 at the given confidence level."""
    tail = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(samples, [tail, 1.0 - tail], axis=0)
    return lo, hi
