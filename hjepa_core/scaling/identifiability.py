"""What the data can and cannot pin down, said in the result instead of printed as a confident number.

A factor observed at only two values gives two points on its curve a x^-alpha: any exponent fits
them once the coefficient (and epsilon) adjust, so a_F and alpha_F are not identified. epsilon, the
limit as every factor grows without bound, then depends on how that curve is extrapolated, so it is
not identified either. What stays identified is the difference the factor makes between its two
values (the result's `effects`), and every prediction at observed values.

After the fit, a factor whose coefficient is 0 has no detectable effect (its exponent is then
arbitrary, and reported as unidentified), an exponent at the edge of the search box is limited by the box, not the data, and an
epsilon at 0 is held there by its constraint (a one-sided interval, not a measured floor).
"""

from __future__ import annotations

import numpy as np

from hjepa_core.scaling.inputs import FitData

MIN_LEVELS = 3  # distinct values a factor needs to pin both its coefficient and its exponent
BOUND_RTOL = 1e-3  # an exponent within this relative distance of a bound is "at the bound"


def param_names(factors: tuple[str, ...]) -> list[str]:
    """Parameter order used everywhere: epsilon, a_F per factor, alpha_F per factor."""
    return ["epsilon", *(f"a_{f}" for f in factors), *(f"alpha_{f}" for f in factors)]


def levels(data: FitData) -> dict[str, np.ndarray]:
    """The distinct observed values of each factor."""
    return {f: np.unique(data.x[:, i]) for i, f in enumerate(data.factors)}


def unidentified(data: FitData) -> dict[str, str]:
    """Parameters the design cannot identify, each with the reason."""
    reasons: dict[str, str] = {}
    for f, values in levels(data).items():
        if values.size < MIN_LEVELS:
            shown = ", ".join(f"{v:g}" for v in values)
            reasons[f"a_{f}"] = reasons[f"alpha_{f}"] = (
                f"factor {f} has only {values.size} distinct values ({shown}); at least {MIN_LEVELS} are "
                f"needed to pin both a_{f} and alpha_{f}"
            )
            reasons.setdefault(
                "epsilon", f"epsilon depends on extrapolating factor {f} beyond its {values.size} values"
            )
    return reasons


def without_effect(factors: tuple[str, ...], params: np.ndarray) -> dict[str, str]:
    """Exponents of factors whose fitted coefficient is 0: any exponent fits equally."""
    return {
        f"alpha_{f}": f"a_{f} = 0 (no effect of {f} in this data): any exponent fits equally"
        for i, f in enumerate(factors)
        if params[1 + i] <= 0
    }


def design_warnings(data: FitData) -> list[str]:
    """Warnings about the design, before fitting."""
    out = []
    for f, values in levels(data).items():
        if values.size < MIN_LEVELS:
            out.append(
                f"unidentified: factor {f} has {values.size} distinct values; a_{f}, alpha_{f} and epsilon are "
                f"reported as unidentified (effect_{f}, the change between its values, is identified)"
            )
    if (data.y < 0).any():
        out.append(f"target {data.target!r} has negative values; the law (all terms >= 0) cannot reach them")
    return out


def fit_warnings(
    factors: tuple[str, ...],
    params: np.ndarray,
    samples: np.ndarray | None,
    alpha_bounds: tuple[float, float],
    skip: set[str],
) -> list[str]:
    """Warnings about the fitted parameters (vectors in param_names order); names in skip are not checked."""
    k = len(factors)
    lo, hi = alpha_bounds
    out = []
    if "epsilon" not in skip and params[0] <= 0:
        share = "" if samples is None else f" (and in {np.mean(samples[:, 0] <= 0):.0%} of the resamples)"
        out.append(
            f"epsilon = 0 is at its bound{share}: the data would put the floor below 0, so the other terms "
            "absorb it; epsilon and the smallest exponents are only as certain as that bound makes them look"
        )
    for i, f in enumerate(factors):
        if f"a_{f}" in skip:
            continue
        a, alpha = params[1 + i], params[1 + k + i]
        if a <= 0:
            out.append(f"a_{f} = 0: factor {f} shows no effect in this data, so alpha_{f} is not determined")
        elif alpha <= lo * (1 + BOUND_RTOL) or alpha >= hi * (1 - BOUND_RTOL):
            out.append(
                f"alpha_{f} = {alpha:.4g} is at the edge of alpha_bounds {tuple(alpha_bounds)}: the bound, "
                "not the data, limits it"
            )
    return out
