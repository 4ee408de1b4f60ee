"""Which solver fits which objective (ScalingFitConfig.objective); both return the solver's types.

- `wls`: weighted least squares on y by variable projection (solver.py), for a success or error
  rate in [0, 1] with binomial noise;
- `huber-log`: Chinchilla's Approach 3, a Huber loss on log-residuals minimised by L-BFGS
  (huber_log.py), for a loss: positive, compared on a log scale, with outliers.

The full-data fit, the bootstrap and leave-one-out all come through here, so every objective gets
the same intervals, diagnostics and result.
"""

from __future__ import annotations

import numpy as np

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling import huber_log, solver
from hjepa_core.scaling.solver import PointFit, Problem, Solutions

METHODS = {
    "wls": "variable projection: exact NNLS for (epsilon, a_i), grid + multi-start Levenberg-Marquardt for alpha_i",
    "huber-log": "Chinchilla Approach 3: Huber loss (delta {delta:g}) on log-residuals of the log-sum-exp form, "
    "L-BFGS from the best points of a start grid",
}


def method(config: ScalingFitConfig) -> str:
    """The fit's method, in words, as the result reports it."""
    return METHODS[config.objective].format(delta=config.huber_delta)


def fit_point(problem: Problem, config: ScalingFitConfig, rng: np.random.Generator) -> PointFit:
    """The full-data fit with the configured objective."""
    module = huber_log if config.objective == "huber-log" else solver
    return module.fit_point(problem, config, rng)


def fit_reweighted(problem: Problem, counts: np.ndarray, point: PointFit, config: ScalingFitConfig) -> Solutions:
    """Refits for many row multiplicities (bootstrap, leave-one-out) with the configured objective."""
    module = huber_log if config.objective == "huber-log" else solver
    return module.fit_reweighted(problem, counts, point, config)
