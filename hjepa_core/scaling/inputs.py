"""From a table of runs to validated arrays: the target, the factors and the row weights.

A table is anything with columns by name: a dict of lists or arrays, a pandas DataFrame, rows read
from a CSV. Bad input is a `FitInputError` (a ValueError) that names the problem; the fit never
runs on data it cannot fit honestly.

Weights from information: a success rate p over n episodes has variance p(1 - p) / n, so a run is
weighted by n / (p(1 - p)). p is the observed rate, moved away from 0 and 1 to
max(rate_floor, 1 / (2n)): a rate of 0/20 is not known to be exactly 0, and no single run may
dominate the fit. Weights are rescaled to mean 1 (the fit does not depend on their scale).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hjepa_core.scaling.law import transform_target
from hjepa_core.scaling.nnls import MAX_UNKNOWNS

MAX_FACTORS = MAX_UNKNOWNS - 1  # epsilon is the other unknown of the linear sub-problem


class FitInputError(ValueError):
    """The table cannot be fitted as asked (the message names the column or the problem)."""


@dataclass(frozen=True)
class FitData:
    """Validated inputs of a fit: n runs, k factors."""

    factors: tuple[str, ...]
    x: np.ndarray  # (n, k), positive
    y: np.ndarray  # (n,), the fitted target (after the transform)
    weights: np.ndarray  # (n,), positive, mean 1
    target: str
    transform: str

    @property
    def n_points(self) -> int:
        return int(self.y.shape[0])

    @property
    def n_params(self) -> int:
        return 1 + 2 * len(self.factors)


def _column(table: Any, name: str, role: str) -> np.ndarray:
    try:
        present = name in table
    except TypeError:
        present = False
    if not present:
        columns = list(table.keys()) if hasattr(table, "keys") else []
        raise FitInputError(f"{role} column {name!r} is missing; columns are {columns}")
    try:
        values = np.asarray(table[name], dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise FitInputError(f"{role} column {name!r} is not numeric: {exc}") from None
    bad = ~np.isfinite(values)
    if bad.any():
        rows = np.flatnonzero(bad)[:5].tolist()
        raise FitInputError(f"{role} column {name!r} has {int(bad.sum())} missing or non-finite values (rows {rows})")
    return values


def information_weights(rates: np.ndarray, episodes: np.ndarray, rate_floor: float) -> np.ndarray:
    """n / (p(1 - p)) per run, p moved to at least max(rate_floor, 1/(2n)) from 0 and 1 (module doc)."""
    floor = np.maximum(rate_floor, 0.5 / episodes)
    p = np.clip(rates, floor, 1.0 - floor)
    return episodes / (p * (1.0 - p))


def prepare_data(
    table: Mapping[str, Sequence[float]] | Any,
    target: str,
    factors: Sequence[str],
    *,
    transform: str = "x",
    weights: str | None = None,
    episodes: str | None = None,
    rate_floor: float = 0.01,
    weighting: bool = True,
    min_residual_dof: int = 1,
) -> FitData:
    """Validate a table and turn it into FitData.

    `weights` names a column of explicit positive weights; `episodes` names a column of episode counts,
    from which information weights are computed (the target must then be a rate in [0, 1]). With
    `weighting=False` (or neither column) every run weighs the same.
    """
    factors = tuple(factors)
    if not factors:
        raise FitInputError("factors: at least one factor is needed")
    if len(set(factors)) != len(factors):
        raise FitInputError(f"factors: each factor may appear once, got {list(factors)}")
    if len(factors) > MAX_FACTORS:
        raise FitInputError(f"factors: at most {MAX_FACTORS} factors are supported, got {len(factors)}")
    if target in factors:
        raise FitInputError(f"target {target!r} is also listed as a factor")
    if weights is not None and episodes is not None:
        raise FitInputError("give either a weights column or an episodes column, not both")
    try:
        y = transform_target(_column(table, target, "target"), transform)
    except FitInputError:
        raise
    except ValueError as exc:
        raise FitInputError(str(exc)) from None
    x = np.stack([_column(table, f, "factor") for f in factors], axis=1)
    n = y.shape[0]
    if x.shape[0] != n:
        raise FitInputError(f"columns differ in length: target has {n} rows, factors {x.shape[0]}")
    for j, f in enumerate(factors):
        if (x[:, j] <= 0).any():
            raise FitInputError(
                f"factor {f!r} has non-positive values ({int((x[:, j] <= 0).sum())} rows); a power law needs x > 0"
            )
        if np.unique(x[:, j]).size < 2:
            raise FitInputError(f"factor {f!r} does not vary (every run has {f} = {x[0, j]:g}); drop it")
    n_params = 1 + 2 * len(factors)
    if n < n_params + min_residual_dof:
        raise FitInputError(
            f"too few runs: {n} runs for {n_params} parameters (epsilon, a_F, alpha_F per factor); "
            f"need at least {n_params + min_residual_dof}"
        )
    n_settings = np.unique(x, axis=0).shape[0]
    if n_settings < n_params:
        raise FitInputError(
            f"too few distinct factor settings: {n_settings} for {n_params} parameters; "
            "repeated seeds of one setting do not pin a curve"
        )

    w = np.ones(n)
    if weighting and weights is not None:
        w = _column(table, weights, "weights")
        if (w <= 0).any():
            raise FitInputError(f"weights column {weights!r} must be positive ({int((w <= 0).sum())} rows are not)")
    elif weighting and episodes is not None:
        n_episodes = _column(table, episodes, "episodes")
        if (n_episodes < 1).any():
            raise FitInputError(f"episodes column {episodes!r} must be >= 1 in every row")
        if ((y < 0) | (y > 1)).any():
            raise FitInputError(
                f"information weights need a rate in [0, 1]; target {target!r} (transform {transform!r}) is not"
            )
        w = information_weights(y, n_episodes, rate_floor)
    if np.unique(y).size < 2:
        # A constant target (say success 0 in every run) has nothing for a law to explain; a fit would
        # read exponents out of noise-free flatness.
        raise FitInputError(f"target {target!r} does not vary (every run has {y[0]:g}); there is nothing to fit")
    return FitData(factors=factors, x=x, y=y, weights=w / w.mean(), target=target, transform=transform)
