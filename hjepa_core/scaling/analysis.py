"""One call from a table of runs to a fit worth trusting: validate, fit, bootstrap, diagnose, warn."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling.bootstrap import bootstrap_params, percentile_interval
from hjepa_core.scaling.diagnostics import evaluate_params, leave_one_out, weighted_r2
from hjepa_core.scaling.objectives import fit_point
from hjepa_core.scaling.solver import PointFit, Problem
from hjepa_core.scaling.identifiability import (
    design_warnings,
    fit_warnings,
    param_names,
    unidentified,
    without_effect,
)
from hjepa_core.scaling.inputs import FitData, FitInputError, prepare_data
from hjepa_core.scaling.law import EQ15_FACTORS, EQ15_TRANSFORM
from hjepa_core.scaling.result import Estimate, ScalingFit

MIN_CONVERGED_FRACTION = 0.95  # below this share of converged refits, the intervals get a warning
START_SPREAD_RTOL = 1e-3  # starts that reach the best objective but disagree on alpha more than this


def fit_scaling_law(
    table: Mapping[str, Sequence[float]] | Any,
    target: str = "success",
    factors: Sequence[str] = EQ15_FACTORS,
    *,
    transform: str = EQ15_TRANSFORM,
    weights: str | None = None,
    episodes: str | None = None,
    config: ScalingFitConfig | None = None,
) -> ScalingFit:
    """Fit y = epsilon + sum_i a_i x_i^-alpha_i to a table of runs (defaults: Eq. 15, y = 1 - success, P, D, L).

    `table` maps column names to values (a dict of lists, a DataFrame); `weights` names a column of
    explicit weights, `episodes` a column of episode counts for information weights (inputs.py).
    Raises FitInputError (a ValueError) naming the problem when the table cannot be fitted.
    """
    config = config or ScalingFitConfig()
    data = prepare_data(
        table,
        target,
        factors,
        transform=transform,
        weights=weights,
        episodes=episodes,
        rate_floor=config.rate_floor,
        weighting=config.weighting,
        min_residual_dof=config.min_residual_dof,
    )
    return fit_data(data, config)


def fit_data(data: FitData, config: ScalingFitConfig | None = None) -> ScalingFit:
    """Fit validated data (see fit_scaling_law)."""
    config = config or ScalingFitConfig()
    if config.objective == "huber-log" and (data.y <= 0).any():
        raise FitInputError(
            f"objective 'huber-log' fits log y, and target {data.target!r} (transform {data.transform!r}) has "
            f"{int((data.y <= 0).sum())} values <= 0; use objective 'wls' for a rate that can reach 0"
        )
    problem = Problem.from_data(data, config)
    start_seed, bootstrap_seed = np.random.SeedSequence(config.seed).spawn(2)
    point = fit_point(problem, config, np.random.default_rng(start_seed))
    point_params = problem.original_params(point.theta, point.alpha)
    fitted = evaluate_params(data.x, point_params)

    samples = converged = None
    degenerate = 0
    if config.n_bootstrap:
        boot = bootstrap_params(problem, point, config, np.random.default_rng(bootstrap_seed))
        degenerate = boot.degenerate
        if len(boot.params):  # every resample degenerate: no interval, as without a bootstrap
            samples, converged = boot.params, boot.converged
    loo_predictions = loo_converged = None
    if config.leave_one_out:
        loo_predictions, loo_converged = leave_one_out(problem, point, config)

    by_design = unidentified(data)
    reasons = {**without_effect(data.factors, point_params), **by_design}
    convergence = point.convergence(data.factors)
    convergence["bootstrap_converged_fraction"] = None if converged is None else float(converged.mean())
    convergence["bootstrap_degenerate"] = degenerate
    convergence["loo_converged_fraction"] = None if loo_converged is None else float(loo_converged.mean())
    warnings = (
        design_warnings(data)
        + fit_warnings(data.factors, point_params, samples, config.alpha_bounds, skip=set(by_design))
        + _convergence_warnings(point, convergence, data.factors, reasons,
                                "lbfgs_max_iter" if config.objective == "huber-log" else "max_iter")
    )
    return ScalingFit(
        data=data,
        config=config,
        point=point_params,
        samples=samples,
        params=_estimates(data.factors, point_params, samples, config.confidence, reasons),
        effects=_effects(data, point_params, samples, config.confidence),
        fitted=fitted,
        r2=weighted_r2(data.y, fitted, data.weights),
        r2_unweighted=weighted_r2(data.y, fitted, np.ones_like(data.y)),
        loo_predictions=loo_predictions,
        convergence=convergence,
        warnings=warnings,
    )


def _estimates(
    factors: tuple[str, ...],
    point: np.ndarray,
    samples: np.ndarray | None,
    confidence: float,
    reasons: dict[str, str],
) -> dict[str, Estimate]:
    lo = hi = np.full(point.shape, None)
    if samples is not None:
        lo, hi = percentile_interval(samples, confidence)
    out = {}
    for j, name in enumerate(param_names(factors)):
        if name in reasons:
            out[name] = Estimate(None, None, None, identified=False, note=reasons[name])
        else:
            out[name] = Estimate(float(point[j]), lo[j], hi[j])
    return out


def _effects(data: FitData, point: np.ndarray, samples: np.ndarray | None, confidence: float) -> dict[str, Estimate]:
    """Per factor, a_F (x_lo^-alpha_F - x_hi^-alpha_F): the drop in y from its lowest to its highest value."""
    k = len(data.factors)
    out = {}
    for i, f in enumerate(data.factors):
        x_lo, x_hi = data.x[:, i].min(), data.x[:, i].max()

        def effect(params: np.ndarray) -> np.ndarray:
            a, alpha = params[..., 1 + i], params[..., 1 + k + i]
            return a * (x_lo ** (-alpha) - x_hi ** (-alpha))

        lo = hi = None
        if samples is not None:
            lo, hi = percentile_interval(effect(samples), confidence)
        out[f] = Estimate(float(effect(point)), lo, hi, note=f"change of y from {f}={x_lo:g} to {f}={x_hi:g}")
    return out


def _convergence_warnings(
    point: PointFit, convergence: dict[str, Any], factors: tuple[str, ...], reasons: dict[str, str], max_iter: str
) -> list[str]:
    out = []
    if not convergence["converged"]:
        out.append(f"the best start did not converge within {max_iter}; raise it or check the data")
    for key in ("bootstrap_converged_fraction", "loo_converged_fraction"):
        share = convergence[key]
        if share is not None and share < MIN_CONVERGED_FRACTION:
            out.append(f"{key.rsplit('_', 2)[0]}: only {share:.0%} of the refits converged; intervals may be too wide")
    if convergence["bootstrap_degenerate"]:
        out.append(f"bootstrap: {convergence['bootstrap_degenerate']} resamples were degenerate (too few distinct "
                   "factor settings to pin the curve) and were skipped; intervals come from the rest")
    for i, f in enumerate(factors):
        spread = convergence["alpha_spread_at_best"][f]
        if f"alpha_{f}" not in reasons and spread > START_SPREAD_RTOL * point.alpha[i]:
            out.append(
                f"alpha_{f} differs by {spread:.3g} between starts that reach the best objective: weakly determined"
            )
    return out
