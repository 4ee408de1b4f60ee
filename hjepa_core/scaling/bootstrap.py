"""Uncertainty by the bootstrap over runs: resample runs (rows) with replacement, refit each resample.

A run is the unit that was sampled (one trained model, one evaluation), so runs are resampled, never
individual episodes or metric points. Each resample is refitted with the same procedure as the data
(its own coarse global search plus a warm start, then refinement; see solver.py), and every parameter
gets a percentile interval from the refits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling.solver import PointFit, Problem, fit_reweighted


@dataclass(frozen=True)
class BootstrapSamples:
    params: np.ndarray  # (B, 1 + 2k): epsilon, a_i, alpha_i in the table's units
    converged: np.ndarray  # (B,) bool


def resample_counts(n_runs: int, n_resamples: int, rng: np.random.Generator) -> np.ndarray:
    """How often each run is drawn in each resample of n_runs draws with replacement: (B, n_runs)."""
    return rng.multinomial(n_runs, np.full(n_runs, 1.0 / n_runs), size=n_resamples).astype(float)


def bootstrap_params(
    problem: Problem, point: PointFit, config: ScalingFitConfig, rng: np.random.Generator
) -> BootstrapSamples:
    """Refit config.n_bootstrap resamples of the runs; parameters of every refit."""
    counts = resample_counts(problem.y.shape[0], config.n_bootstrap, rng)
    refits = fit_reweighted(problem, counts, point, config)
    return BootstrapSamples(problem.original_params(refits.theta, refits.alpha), refits.converged)


def percentile_interval(samples: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """Equal-tailed percentile interval along axis 0 at the given confidence level."""
    tail = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(samples, [tail, 1.0 - tail], axis=0)
    return lo, hi
