"""The next most informative cells: where new runs would shrink the exponents' bootstrap intervals most.

    fit = fit_scaling_law(table, episodes="episodes", config=ScalingFitConfig(leave_one_out=False))
    cells = candidate_grid({"P": [1e5, 4e5, 2e6], "D": [60, 120, 240], "L": [1, 2, 3]}, fit.factors)
    best = suggest_cells(fit, cells, runs=2, episodes=8, run_episodes=table["episodes"], n=3)
    best[0].x, best[0].widths_after, best[0].gain

Method: a preposterior analysis on the fit's own bootstrap draws, linear-Gaussian in normal scores
(`suggest_cells`).

1. The bootstrap draws theta_b of the parameters stand for what the runs so far say about them. At
   each candidate cell x_c the law under every draw gives the predictive draws y_cb = Eq. 15(x_c; theta_b).
2. z = (the identified exponents alpha_F, y_c of every candidate), draw by draw, is mapped column by
   column to normal scores (rank -> standard normal quantile: a Gaussian copula), and C is the scores'
   covariance. Scores make the linear step below hold for relations that are monotone but far from
   linear (a cell far outside the data, whose prediction grows like D^-alpha) and for exponents piled
   up at a bound of the search box, where the draws' plain covariance understates the link.
3. Running r runs at cell c observes their mean, y_c + e with Var e = sigma_c^2 / r, where sigma_c^2 is
   one run's noise (`observation_variance`): binomial, p(1 - p) / episodes at the predicted rate, times
   the fit's over-dispersion (its chi^2 per degree of freedom under the information weights, when
   above 1: the spread between seeds beyond the episodes' own noise); for a target without episodes,
   the fit's weighted residual variance. In scores that is sigma_c^2 / (r s_c^2), s_c the robust
   spread (IQR / 1.349) of the draws' y_c.
4. Conditioning on that observation (the Gaussian, Kalman, update) gives
   C' = C - C[:, c] C[c, :] / (C[c, c] + noise_c): each exponent's score variance falls by
   Cov(alpha_F, y_c)^2 / (Var y_c + noise_c), and its interval is expected to shrink by
   sqrt(C'_FF / C_FF): the width after is the fit's percentile width times that factor. This is the
   linearised Fisher update (Sigma^-1 + r J'J / sigma^2)^-1 with the draws' own predictions in place of
   the Jacobian J, so it needs neither the law's derivatives nor a parameterisation of its coefficients.
5. A cell's gain is the sum over exponents of the relative width reductions 1 - w'_F / w_F. A factor
   observed at fewer than MIN_LEVELS values has no identified exponent and so no interval to shrink;
   a cell at a new value of it identifies alpha_F, which counts as a gain of 1 (its width goes from
   unbounded to finite; what it will be the draws cannot say, so widths_after shows None for it).
6. The n suggestions are picked greedily: the best cell, then C is conditioned on its runs (and the
   values it adds are counted as observed), then the best cell given that, and so on, so three
   suggestions are three complementary cells rather than one cell three times. `rank="gain"` orders
   by gain; `rank="gain_per_cpu_second"` by gain over the cell's cost.

What it assumes: the draws are a fair picture of the uncertainty (the bootstrap is), the law holds at
the candidate (an extrapolated cell is judged by the law's own extrapolation), and one Gaussian step in
scores describes what a finite outcome does to the draws. Reweighting the draws by simulated outcomes
(importance sampling) was tried too: it ranks the same cells first, but a few hundred draws leave too
few with weight to give a width, and it promised intervals a fifth of what refits then gave. The
widths after are estimates, not promises; tests/core/test_scaling_suggest.py checks the ranking by
refitting with simulated runs. Cost (`CostModel`): CPU-seconds of one run as c * P^b fitted to runs
whose cost was measured, a cell's cost its runs times that.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from scipy.stats import norm, rankdata

from hjepa_core.scaling.identifiability import MIN_LEVELS
from hjepa_core.scaling.inputs import FitInputError, information_weights
from hjepa_core.scaling.law import power_law_sum
from hjepa_core.scaling.result import ScalingFit

RANKS = ("gain", "gain_per_cpu_second")
Rank = Literal["gain", "gain_per_cpu_second"]
MIN_DRAWS = 20  # fewer bootstrap draws than this give no covariance worth conditioning
COST_EXPONENT_BOUNDS = (0.0, 2.0)  # run cost ~ P^b: b is fitted, and held in these bounds
NORMAL_IQR = 1.349  # interquartile range of a standard normal
DEFAULT_COST_EXPONENT = 1.0  # b when the measured runs span a single P: cost proportional to P


@dataclass(frozen=True)
class CostModel:
    """CPU-seconds of one run as `scale * P^exponent`, least squares on log seconds against log P.

    The exponent is fitted when the measured runs span at least two values of P (held within
    COST_EXPONENT_BOUNDS), else DEFAULT_COST_EXPONENT (cost proportional to P)."""

    scale: float
    exponent: float
    n_runs: int

    @classmethod
    def fit(cls, params: Sequence[float], seconds: Sequence[float]) -> CostModel | None:
        """From runs' P and measured CPU-seconds (None when no run has a positive measurement)."""
        p, s = np.asarray(params, float).reshape(-1), np.asarray(seconds, float).reshape(-1)
        keep = np.isfinite(p) & np.isfinite(s) & (p > 0) & (s > 0)
        p, s = np.log(p[keep]), np.log(s[keep])
        if p.size == 0:
            return None
        exponent = DEFAULT_COST_EXPONENT
        if np.ptp(p) > 0:
            exponent = float(np.clip(np.polyfit(p, s, 1)[0], *COST_EXPONENT_BOUNDS))
        return cls(scale=float(np.exp(np.mean(s - exponent * p))), exponent=exponent, n_runs=int(p.size))

    def predict(self, params: Sequence[float] | float) -> np.ndarray:
        return self.scale * np.asarray(params, float) ** self.exponent

    def to_dict(self) -> dict[str, Any]:
        return {"model": "cpu_seconds = scale * P^exponent", "scale": self.scale, "exponent": self.exponent,
                "measured_runs": self.n_runs}


@dataclass(frozen=True)
class Suggestion:
    """One candidate cell chosen, with what its runs are expected to do to the exponents' intervals."""

    rank: int  # 1 = first
    index: int  # row of the candidates array
    x: dict[str, float]
    runs: int
    widths_now: dict[str, float | None]  # alpha_F -> current interval width (None: unidentified)
    widths_after: dict[str, float | None]  # after this cell's runs alone
    widths_after_batch: dict[str, float | None]  # after this cell's and those ranked above it
    identifies: list[str]  # exponents this cell identifies (a new value of a factor seen at too few)
    gain: float  # sum over exponents of 1 - width_after / width_now, + 1 per exponent identified
    cpu_seconds: float | None
    predicted: dict[str, float | None]  # the law's y at the cell, with its interval (value, lo, hi)
    noise_sd: float  # one run's noise at the cell, on y's scale
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"rank": self.rank, "cell": dict(self.x), "runs": self.runs, "widths_now": self.widths_now,
                "widths_after": self.widths_after, "widths_after_batch": self.widths_after_batch,
                "identifies": list(self.identifies), "gain": self.gain, "cpu_seconds": self.cpu_seconds,
                "predicted": self.predicted, "noise_sd": self.noise_sd, "notes": list(self.notes)}


def candidate_grid(levels: Mapping[str, Sequence[float]], factors: Sequence[str]) -> np.ndarray:
    """Every combination of candidate values, one column per factor in `factors` order: (m, k)."""
    missing = [f for f in factors if f not in levels]
    if missing:
        raise FitInputError(f"candidate levels lack factor(s) {missing}")
    return np.array(list(itertools.product(*(levels[f] for f in factors))), dtype=float).reshape(-1, len(factors))


def _rate(fit: ScalingFit, y: np.ndarray) -> np.ndarray:
    """y back on the scale of the stored rate (Eq. 15 fits 1 - success)."""
    return 1.0 - y if fit.data.transform == "1-x" else y


def observation_variance(
    fit: ScalingFit, x: np.ndarray, episodes: float | None, run_episodes: Sequence[float] | None = None
) -> np.ndarray:
    """One new run's noise variance on y's scale at each cell x (m, k) (module doc, step 3).

    With `episodes` (the new runs' evaluation episodes; the target a rate): p(1 - p) / episodes averaged
    over the predictive draws of the rate p at the cell (the point estimate alone would call a cell
    whose extrapolation leaves [0, 1] noise-free), p held max(rate_floor, 1 / (2 episodes)) from 0 and
    1 as the fit's weights hold it, times the over-dispersion when `run_episodes` (the fitted runs'
    episodes, in their order) is given. Without `episodes`: the fit's weighted residual variance (a run
    of the fitted runs' mean weight)."""
    data = fit.data
    dof = max(data.n_points - data.n_params, 1)
    if episodes is None:
        variance = float(np.sum(data.weights * fit.residuals**2) / dof)
        return np.full(x.shape[0], max(variance, 1e-12))
    if episodes < 1:
        raise FitInputError(f"episodes must be >= 1, got {episodes}")
    dispersion = 1.0
    if run_episodes is not None:
        n = np.asarray(run_episodes, float).reshape(-1)
        if n.shape[0] != data.n_points:
            raise FitInputError(f"run_episodes has {n.shape[0]} values for {data.n_points} fitted runs")
        information = information_weights(_rate(fit, data.y), n, fit.config.rate_floor)
        dispersion = max(1.0, float(np.sum(information * fit.residuals**2) / dof))
    params = fit.point[None] if fit.samples is None else fit.samples
    floor = max(fit.config.rate_floor, 0.5 / episodes)
    p = np.clip(_rate(fit, power_law_sum(x, *_split(params, len(fit.factors)))), floor, 1.0 - floor)
    return dispersion * np.mean(p * (1.0 - p), axis=0) / episodes


def _split(params: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(epsilon, coefficients, exponents) of parameter vectors in param_names order (batched)."""
    return params[..., 0], params[..., 1 : 1 + k], params[..., 1 + k :]


def suggest_cells(
    fit: ScalingFit,
    candidates: np.ndarray,
    *,
    runs: int | Sequence[int] = 1,
    episodes: float | None = None,
    run_episodes: Sequence[float] | None = None,
    cpu_seconds: Sequence[float] | None = None,
    n: int = 3,
    rank: Rank = "gain",
) -> list[Suggestion]:
    """The n candidate cells (rows of `candidates`, (m, k) in fit.factors order) whose runs are
    expected to shrink the exponents' bootstrap intervals most, picked greedily (module doc).

    `runs` is how many runs a cell gets (one number, or one per candidate); `episodes` the evaluation
    episodes of each (None for a target that is not a rate); `run_episodes` the fitted runs' episodes,
    for the over-dispersion; `cpu_seconds` each candidate's cost (all its runs), needed for
    rank="gain_per_cpu_second". Raises FitInputError when the fit has no usable draws or the
    candidates do not fit it."""
    if fit.samples is None or fit.samples.shape[0] < MIN_DRAWS:
        drawn = 0 if fit.samples is None else fit.samples.shape[0]
        raise FitInputError(f"the fit has {drawn} bootstrap draws; suggestions need at least {MIN_DRAWS} "
                            "(fit with n_bootstrap > 0)")
    if rank not in RANKS:
        raise FitInputError(f"rank must be one of {RANKS}, got {rank!r}")
    factors, k = fit.factors, len(fit.factors)
    x = np.atleast_2d(np.asarray(candidates, float))
    if x.shape[1] != k or x.shape[0] == 0 or not np.isfinite(x).all() or (x <= 0).any():
        raise FitInputError(f"candidates must be positive and finite, one column per factor {factors}")
    m = x.shape[0]
    r = np.broadcast_to(np.asarray(runs, int), (m,)).copy()
    if (r < 1).any():
        raise FitInputError("every candidate needs at least one run")
    cost = None if cpu_seconds is None else np.broadcast_to(np.asarray(cpu_seconds, float), (m,)).copy()
    if rank == "gain_per_cpu_second" and (cost is None or not (np.isfinite(cost) & (cost > 0)).all()):
        raise FitInputError("rank 'gain_per_cpu_second' needs a positive cost for every candidate")
    if n < 1:
        raise FitInputError(f"n must be >= 1, got {n}")

    samples = fit.samples
    draws = power_law_sum(x, *_split(samples, k))  # (B, m)
    noise_y = observation_variance(fit, x, episodes, run_episodes)
    names = [f"alpha_{f}" for f in factors]
    widths_now = {name: _width(fit, name) for name in names}
    tracked = [j for j, name in enumerate(names) if widths_now[name] is not None]  # identified exponents
    z = np.concatenate([samples[:, [1 + k + j for j in tracked]], draws], axis=1)
    cov = np.atleast_2d(np.cov(normal_scores(z), rowvar=False))
    t = len(tracked)
    noise = noise_y * np.diag(cov)[t:] / robust_spread(draws) ** 2  # y's noise in score units (step 3)
    prior = np.diag(cov)[:t].copy()
    observed = [set(np.unique(fit.data.x[:, i]).tolist()) for i in range(k)]  # grows with the batch
    point = power_law_sum(x, *_split(fit.point, k))
    tail = (1.0 - fit.config.confidence) / 2.0
    lo, hi = np.quantile(draws, [tail, 1.0 - tail], axis=0)

    alone = _variance_after(cov, noise / r, t)  # (t, m): each cell's runs alone, against the fit's draws
    out: list[Suggestion] = []
    for position in range(min(n, m)):
        before = _ratio(prior, np.diag(cov)[:t])  # (t,): the batch so far, relative to the fit's widths
        after = _ratio(prior[:, None], _variance_after(cov, noise / r, t))  # (t, m)
        identifies = [_identified_by(names, observed, x[c]) for c in range(m)]
        gain = (before[:, None] - after).sum(axis=0) + np.array([len(ids) for ids in identifies], float)
        score = gain / cost if rank == "gain_per_cpu_second" else gain.copy()
        score[[done.index for done in out]] = -np.inf  # one suggestion per cell; more runs of it are its `runs`
        c = int(np.argmax(score))
        # condition on the chosen cell's runs (step 6), for the next pick and for this one's batch widths
        column = cov[:, t + c].copy()
        cov = cov - np.outer(column, column) / (cov[t + c, t + c] + noise[c] / r[c])
        for i in range(k):
            observed[i].add(float(x[c, i]))
        out.append(Suggestion(
            rank=position + 1,
            index=c,
            x={f: float(x[c, i]) for i, f in enumerate(factors)},
            runs=int(r[c]),
            widths_now=widths_now,
            widths_after=_widths(names, tracked, widths_now, _ratio(prior, alone[:, c])),
            widths_after_batch=_widths(names, tracked, widths_now, _ratio(prior, np.diag(cov)[:t])),
            identifies=identifies[c],
            gain=float(gain[c]),
            cpu_seconds=None if cost is None else float(cost[c]),
            predicted={"value": float(point[c]), "lo": float(lo[c]), "hi": float(hi[c])},
            noise_sd=float(np.sqrt(noise_y[c])),
            notes=_notes(fit, x[c], identifies[c]),
        ))
    return out


def normal_scores(z: np.ndarray) -> np.ndarray:
    """Each column's ranks (ties averaged) mapped to standard normal quantiles: (B, q) -> (B, q)."""
    return norm.ppf((rankdata(z, axis=0) - 0.5) / z.shape[0])


def robust_spread(draws: np.ndarray) -> np.ndarray:
    """Per column, IQR / 1.349 (the sd of a normal with that IQR); the sd where the IQR is 0; never 0."""
    q25, q75 = np.quantile(draws, [0.25, 0.75], axis=0)
    spread = (q75 - q25) / NORMAL_IQR
    spread = np.where(spread > 0, spread, draws.std(axis=0))
    return np.where(spread > 0, spread, 1e-12)


def _variance_after(cov: np.ndarray, noise: np.ndarray, t: int) -> np.ndarray:
    """(t, m): each tracked exponent's variance after observing cell c alone with noise[c] (step 4)."""
    obs = np.diag(cov)[t:] + noise
    return np.diag(cov)[:t, None] - cov[:t, t:] ** 2 / np.where(obs > 0, obs, np.inf)


def _identified_by(names: list[str], observed: list[set[float]], cell: np.ndarray) -> list[str]:
    """Exponents whose factor is seen at too few values and reaches MIN_LEVELS with this cell's value."""
    return [names[i] for i, values in enumerate(observed)
            if len(values) < MIN_LEVELS and cell[i] not in values and len(values) + 1 >= MIN_LEVELS]


def _width(fit: ScalingFit, name: str) -> float | None:
    est = fit.params[name]
    if not est.identified or est.lo is None or est.hi is None:
        return None
    return float(est.hi - est.lo)


def _ratio(prior: np.ndarray, posterior: np.ndarray) -> np.ndarray:
    """sqrt(posterior / prior), elementwise (the expected width over the fit's); 1 where the draws do not vary."""
    safe = prior > 0
    return np.where(safe, np.sqrt(np.clip(posterior, 0.0, None) / np.where(safe, prior, 1.0)), 1.0)


def _widths(names: list[str], tracked: list[int], now: dict[str, float | None],
            ratio: np.ndarray) -> dict[str, float | None]:
    out: dict[str, float | None] = {name: None for name in names}
    for row, j in enumerate(tracked):
        out[names[j]] = float(now[names[j]] * ratio[row])
    return out


def _notes(fit: ScalingFit, cell: np.ndarray, identifies: list[str]) -> list[str]:
    notes = []
    for i, f in enumerate(fit.factors):
        observed = fit.data.x[:, i]
        if cell[i] < observed.min() or cell[i] > observed.max():
            notes.append(f"extrapolation: {f}={cell[i]:g} is outside the fitted [{observed.min():g}, "
                         f"{observed.max():g}]; judged by the law's own extrapolation")
    for name in identifies:
        notes.append(f"identifies {name}: a third value of its factor, so its interval exists after the run; "
                     "the draws cannot say how wide")
    return notes
