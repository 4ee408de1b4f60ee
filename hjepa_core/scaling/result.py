"""The result of a scaling-law fit: parameters with intervals, diagnostics, warnings; `to_dict()` for JSON."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling.diagnostics import predict_with_interval
from hjepa_core.scaling.identifiability import MIN_LEVELS, levels
from hjepa_core.scaling.inputs import FitData, FitInputError
from hjepa_core.scaling.objectives import method



def _num(v: Any) -> float | None:
    """A JSON-safe float (None for missing or non-finite)."""
    if v is None:
        return None
    v = float(v)
    return v if np.isfinite(v) else None


@dataclass(frozen=True)
class Estimate:
    """A value with its percentile interval; identified=False means the data cannot pin it (value None)."""

    value: float | None
    lo: float | None
    hi: float | None
    identified: bool = True
    note: str | None = None

    def to_dict(self) -> dict[str, Any]:
        out = {"value": _num(self.value), "lo": _num(self.lo), "hi": _num(self.hi), "identified": self.identified}
        if self.note:
            out["note"] = self.note
        return out


@dataclass(frozen=True)
class Prediction:
    """The law's value at new factor settings, with its interval and what makes it doubtful."""

    factors: tuple[str, ...]
    x: np.ndarray  # (m, k)
    value: np.ndarray  # (m,)
    lo: np.ndarray | None
    hi: np.ndarray | None
    warnings: list[str]

    def to_dict(self) -> dict[str, Any]:
        return {
            "points": [{f: float(v) for f, v in zip(self.factors, row)} for row in self.x],
            "value": [_num(v) for v in self.value],
            "lo": None if self.lo is None else [_num(v) for v in self.lo],
            "hi": None if self.hi is None else [_num(v) for v in self.hi],
            "warnings": list(self.warnings),
        }


@dataclass(frozen=True)
class ScalingFit:
    """A fitted y = epsilon + sum_i a_i x_i^-alpha_i with everything needed to judge and reuse it."""

    data: FitData
    config: ScalingFitConfig
    point: np.ndarray  # (P,) epsilon, a_F..., alpha_F... in the table's units (param_names order)
    samples: np.ndarray | None  # (B, P) bootstrap refits, same order; None without bootstrap
    params: dict[str, Estimate]
    effects: dict[str, Estimate]  # per factor: the drop in y from its lowest to its highest observed value
    fitted: np.ndarray  # (n,)
    r2: float
    r2_unweighted: float
    loo_predictions: np.ndarray | None  # (n,)
    convergence: dict[str, Any]
    warnings: list[str] = field(default_factory=list)

    @property
    def factors(self) -> tuple[str, ...]:
        return self.data.factors

    @property
    def residuals(self) -> np.ndarray:
        return self.data.y - self.fitted

    @property
    def rmse(self) -> float:
        return float(np.sqrt(np.mean(self.residuals**2)))

    @property
    def loo_residuals(self) -> np.ndarray | None:
        return None if self.loo_predictions is None else self.data.y - self.loo_predictions

    @property
    def loo_rmse(self) -> float | None:
        r = self.loo_residuals
        return None if r is None else float(np.sqrt(np.mean(r**2)))

    def value(self, name: str) -> float | None:
        """A parameter's point estimate (None when unidentified)."""
        return self.params[name].value

    def predict(self, points: Mapping[str, Sequence[float]] | np.ndarray) -> Prediction:
        """The law at new settings: a mapping factor -> values, or an array (m, k) in factor order."""
        if isinstance(points, Mapping):
            missing = [f for f in self.factors if f not in points]
            if missing:
                raise FitInputError(f"prediction points lack factor(s) {missing}")
            x = np.stack([np.asarray(points[f], dtype=float).reshape(-1) for f in self.factors], axis=1)
        else:
            x = np.atleast_2d(np.asarray(points, dtype=float))
        if x.shape[1] != len(self.factors) or not np.isfinite(x).all() or (x <= 0).any():
            raise FitInputError(f"prediction points must be positive and finite, one column per factor {self.factors}")
        value, lo, hi = predict_with_interval(x, self.point, self.samples, self.config.confidence)
        notes = []
        for i, (f, observed) in enumerate(levels(self.data).items()):
            outside = (x[:, i] < observed.min()) | (x[:, i] > observed.max())
            if outside.any():
                notes.append(f"extrapolation: {f} outside the observed [{observed.min():g}, {observed.max():g}]")
            if observed.size < MIN_LEVELS and (~np.isin(x[:, i], observed)).any():
                notes.append(f"not identified: {f} has {observed.size} observed values and is asked at another")
        return Prediction(self.factors, x, value, lo, hi, notes)

    def to_dict(self) -> dict[str, Any]:
        """Everything but the raw data and bootstrap samples, JSON-ready (what the CLI prints and a store keeps)."""
        loo = self.loo_residuals
        return {
            "target": self.data.target,
            "transform": self.data.transform,
            "factors": list(self.factors),
            "n_points": self.data.n_points,
            "n_params": self.data.n_params,
            "params": {k: v.to_dict() for k, v in self.params.items()},
            "effects": {k: v.to_dict() for k, v in self.effects.items()},
            "r2": _num(self.r2),
            "r2_unweighted": _num(self.r2_unweighted),
            "rmse": _num(self.rmse),
            "loo_rmse": _num(self.loo_rmse),
            "residuals": [_num(v) for v in self.residuals],
            "loo_residuals": None if loo is None else [_num(v) for v in loo],
            "warnings": list(self.warnings),
            "convergence": self.convergence,
            "n_bootstrap": 0 if self.samples is None else int(self.samples.shape[0]),
            "confidence": self.config.confidence,
            "method": method(self.config),
            "config": self.config.model_dump(mode="json"),
        }
