"""Scaling-law fit (paper Eq. 15, §VI): y = epsilon + sum_i a_i x_i^-alpha_i over any named factors.

    from hjepa_core.scaling import fit_scaling_law, plot_fit
    fit = fit_scaling_law(table, target="success", factors=("P", "D", "L"), episodes="episodes")
    fit.params["alpha_P"].value, fit.params["alpha_P"].lo, fit.params["alpha_P"].hi
    fit.predict({"P": [1e8], "D": [2e5], "L": [2]}).to_dict()
    png = plot_fit(fit)
    fit.to_dict()  # JSON-ready: params, effects, r2, residuals, loo_rmse, warnings, convergence

Modules: analysis (`fit_scaling_law`: validate, fit, bootstrap, diagnose, warn), law (the equation),
inputs (validation, information weights), objectives (which solver serves config.objective), solver
(`wls`: the variable-projection solver), nnls (batched exact NNLS), huber_log (`huber-log`:
Chinchilla's Approach 3) and lbfgs (its batched L-BFGS), bootstrap (resampled runs), diagnostics,
identifiability, result, plot; suggest (`suggest_cells`: the next cells whose runs would shrink the
exponents' intervals most, from the fit's bootstrap draws).
"""

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling.analysis import fit_data, fit_scaling_law
from hjepa_core.scaling.identifiability import param_names
from hjepa_core.scaling.inputs import FitData, FitInputError, information_weights, prepare_data
from hjepa_core.scaling.law import (
    COMPUTE_FACTOR,
    EQ15_FACTORS,
    EQ15_TRANSFORM,
    FACTOR_METRICS,
    TARGET_TRANSFORMS,
    power_law_sum,
    transform_target,
)
from hjepa_core.scaling.plot import plot_fit
from hjepa_core.scaling.result import Estimate, Prediction, ScalingFit

__all__ = [
    "COMPUTE_FACTOR",
    "EQ15_FACTORS",
    "EQ15_TRANSFORM",
    "FACTOR_METRICS",
    "TARGET_TRANSFORMS",
    "Estimate",
    "FitData",
    "FitInputError",
    "Prediction",
    "ScalingFit",
    "ScalingFitConfig",
    "fit_data",
    "fit_scaling_law",
    "information_weights",
    "param_names",
    "plot_fit",
    "power_law_sum",
    "prepare_data",
    "transform_target",
]
