"""The `huber-log` objective: Chinchilla's Approach 3 on the law of law.py (Eq. 15 and its kin).

Hoffmann et al. (2022, §3.3 and Appendix D.2) fit L(N, D) = E + A N^-alpha + B D^-beta by writing it
in log space, log L = LSE(a - alpha log N, b - beta log D, e) with A = e^a, B = e^b, E = e^e, and
minimising a Huber loss (delta = 1e-3) of its residuals against log L with L-BFGS from a grid of
starts, keeping the best. Besiroglu et al. (2024, Epoch AI) replicate it on the extracted data.

Here the same form carries any factors: log y = LSE(log epsilon, log a_i - alpha_i log x_i), so the
fitted parameters are those of power_law_sum (epsilon, a_i, alpha_i) and a fit with this objective
is the same ScalingFit as one with `wls`, bootstrap intervals included. The parameters are
optimised as z = (log epsilon, log a~_i, alpha_i), with a~_i in the solver's internal units
(x~ = x / x_ref, see solver.py), exponents inside alpha_bounds and log-coefficients inside a wide
box; a coefficient that ends at the bottom of its box (a factor with no effect) is reported as 0.

How this fit is run:
1. every point of a grid over (log epsilon, log a~_i, alpha_i) is scored (score_grid: the grid is a
   product, so each factor's term is computed once per value pair and starts only add them up);
2. batched L-BFGS (lbfgs.py) from the n_starts best-scoring grid points; the best result is the fit
   (Chinchilla runs L-BFGS from every grid point; scoring first and refining the best is cheaper and
   finds Epoch AI's optimum on the Chinchilla runs, tests/core/test_scaling_objective.py);
3. a bootstrap or leave-one-out refit starts from whichever of those refined optima scores best on
   its own row weights, and is refined the same way.
"""

from __future__ import annotations

import itertools

import numpy as np

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling.lbfgs import minimize_lbfgs
from hjepa_core.scaling.solver import CHUNK_ELEMENTS, PointFit, Problem, Solutions

LOG_COEF_BELOW = 50.0  # log-coefficients may go this far below log(max y): a term e^-50 of y is no term
LOG_COEF_ABOVE = 10.0  # ... and this far above it
FLOOR_FRACTIONS = (0.1, 0.4, 0.7, 0.95)  # start grid: epsilon as fractions of the smallest y
TERM_RANGE = (0.003, 3.0)  # start grid: a~_i (the term at x~ = 1) from this to this multiple of mean y
TERM_POINTS = 4  # ... log-spaced
EXPONENT_POINTS = 5  # start grid: exponents log-spaced over alpha_bounds
MAX_GRID_STARTS = 100_000  # with many factors the grid has fewer term and exponent values, to stay within this


def huber(r: np.ndarray, delta: float) -> np.ndarray:
    """Huber loss: r^2 / 2 for |r| <= delta, delta (|r| - delta / 2) beyond (quadratic core, linear tails)."""
    a = np.abs(r)
    return np.where(a <= delta, 0.5 * r**2, delta * (a - 0.5 * delta))


def _terms(z: np.ndarray, log_x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The law's terms for parameter vectors z (M, 1 + 2k): epsilon (M, 1), a_i x_i^-alpha_i (M, n, k), y (M, n).

    Summed without shifting by the largest term: in the fit's internal units (log x centred,
    log-coefficients boxed, see _box) no term comes near overflow, and this is the fit's innermost loop.
    """
    k = log_x.shape[1]
    powers = np.exp(z[:, None, 1 : 1 + k] - z[:, None, 1 + k :] * log_x[None])
    floor = np.exp(z[:, :1])
    return floor, powers, floor + powers.sum(axis=2)


def log_sum_exp_law(z: np.ndarray, log_x: np.ndarray) -> np.ndarray:
    """Eq. 15 (law.py) in Chinchilla's log-sum-exp form: log y = LSE(e, c_i - alpha_i log x_i).

    z (M, 1 + 2k) holds (e, c_1..c_k, alpha_1..alpha_k) = (log epsilon, log a_i, alpha_i); log_x is
    (n, k); returns log y (M, n).
    """
    return np.log(_terms(z, log_x)[2])


def chinchilla_approach3_objective(
    z: np.ndarray, log_x: np.ndarray, log_y: np.ndarray, omega: np.ndarray, delta: float
) -> tuple[np.ndarray, np.ndarray]:
    """Chinchilla Approach 3 objective (Hoffmann et al. 2022, §3.3 and Appendix D.2), weighted by rows.

    sum_n omega_n Huber_delta(LSE(e, c_i - alpha_i log x_ni) - log y_n) for each parameter vector z
    (M, 1 + 2k) and its row weights omega (M, n) (a bootstrap count times the row's weight). Returns
    the objective (M,) and its gradient in z (M, 1 + 2k): a term's share of y is the derivative of
    the log-sum-exp in its log-coefficient.
    """
    floor, powers, total = _terms(z, log_x)
    r = np.log(total) - log_y[None]
    objective = np.einsum("mn,mn->m", omega, huber(r, delta))
    dr = omega * np.clip(r, -delta, delta) / total  # omega x Huber'(r) / y
    grad_e = np.einsum("mn,m->m", dr, floor[:, 0])[:, None]
    grad_c = np.einsum("mn,mni->mi", dr, powers)
    grad_alpha = -np.einsum("mn,mni,ni->mi", dr, powers, log_x)
    return objective, np.concatenate([grad_e, grad_c, grad_alpha], axis=1)


def _box(problem: Problem, config: ScalingFitConfig) -> tuple[np.ndarray, np.ndarray]:
    """Bounds on z: log-coefficients in a wide box around log(max y), exponents in alpha_bounds."""
    k = problem.n_factors
    top = float(np.log(problem.y.max()))
    lower = np.concatenate([np.full(1 + k, top - LOG_COEF_BELOW), np.full(k, config.alpha_bounds[0])])
    upper = np.concatenate([np.full(1 + k, top + LOG_COEF_ABOVE), np.full(k, config.alpha_bounds[1])])
    return lower, upper


def start_grid(problem: Problem, config: ScalingFitConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The grid of starts over z = (log epsilon, log a~_i, alpha_i), as its axes.

    Returns (floor values e (E,), (c, alpha) pairs of one factor's term (Q, 2), index (C, 1 + k)):
    start j is e[index[j, 0]] with factor i's term at pairs[index[j, 1 + i]].

    Chinchilla's grid is in raw units for language-model losses (a, b in 0..25, e in -1..1.5, alpha,
    beta in 0..2); this one is scale-free, placed by the data: epsilon below the smallest y, each term
    at x~ = 1 (the factor's geometric mean) from a small to a large share of the mean y, exponents
    log-spaced over alpha_bounds.
    """
    k = problem.n_factors
    terms, exps = TERM_POINTS, EXPONENT_POINTS
    while len(FLOOR_FRACTIONS) * (terms * exps) ** k > MAX_GRID_STARTS and max(terms, exps) > 2:
        if terms >= exps:
            terms -= 1
        else:
            exps -= 1
    e_values = np.log(problem.y.min() * np.asarray(FLOOR_FRACTIONS))
    c_values = np.log(problem.y.mean() * np.geomspace(*TERM_RANGE, terms))
    pairs = np.array(list(itertools.product(c_values, np.geomspace(*config.alpha_bounds, exps))))
    index = np.array(list(itertools.product(range(e_values.size), *[range(len(pairs))] * k)))
    return e_values, pairs, index


def grid_starts(e_values: np.ndarray, pairs: np.ndarray, index: np.ndarray) -> np.ndarray:
    """The start grid's points as z vectors (C, 1 + 2k)."""
    return np.concatenate([e_values[index[:, :1]], pairs[index[:, 1:], 0], pairs[index[:, 1:], 1]], axis=1)


def score_grid(problem: Problem, config: ScalingFitConfig, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The objective at every start of the grid for each row-weight vector omega (M, n): (z (C, 1 + 2k), (M, C)).

    The grid is a product, so each factor's term takes only Q distinct columns over the rows; they are
    computed once, and a start's prediction is a sum of gathered columns (no exponential per start).
    """
    e_values, pairs, index = start_grid(problem, config)
    basis = np.exp(pairs[None, :, :1] - pairs[None, :, 1:] * problem.log_x.T[:, None, :])  # (k, Q, n)
    floors, log_y = np.exp(e_values), np.log(problem.y)
    n = problem.y.shape[0]
    per = max(1, CHUNK_ELEMENTS // max(n, 1))
    scores = np.empty((omega.shape[0], index.shape[0]))
    for s in range(0, index.shape[0], per):
        idx = index[s : s + per]
        total = floors[idx[:, 0], None] + sum(basis[i][idx[:, 1 + i]] for i in range(problem.n_factors))
        scores[:, s : s + per] = omega @ huber(np.log(total) - log_y, config.huber_delta).T
    return grid_starts(e_values, pairs, index), scores


def _huber_terms(problem: Problem, z: np.ndarray, delta: float) -> np.ndarray:
    """Huber value of every row under every parameter vector: (n, C), computed in memory-bounded chunks."""
    n = problem.y.shape[0]
    log_y = np.log(problem.y)
    per = max(1, CHUNK_ELEMENTS // max(n * (1 + problem.n_factors), 1))
    parts = [huber(log_sum_exp_law(z[s : s + per], problem.log_x) - log_y[None], delta).T
             for s in range(0, z.shape[0], per)]
    return np.concatenate(parts, axis=1)


def refine(problem: Problem, omega: np.ndarray, z0: np.ndarray, config: ScalingFitConfig) -> Solutions:
    """Batched L-BFGS from z0 (M, 1 + 2k), one problem per row of omega (M, n); memory-bounded chunks."""
    lower, upper = _box(problem, config)
    log_y = np.log(problem.y)
    per = max(1, CHUNK_ELEMENTS // max(omega.shape[1] * (1 + problem.n_factors), 1))
    parts = []
    for s in range(0, omega.shape[0], per):
        w = omega[s : s + per]

        def objective(z: np.ndarray, idx: np.ndarray, w: np.ndarray = w) -> tuple[np.ndarray, np.ndarray]:
            return chinchilla_approach3_objective(z, problem.log_x, log_y, w[idx], config.huber_delta)

        result = minimize_lbfgs(objective, z0[s : s + per], lower, upper, config.lbfgs_max_iter, config.tolerance)
        parts.append(_solutions(problem, result.x, result.objective, result.converged, result.iterations, lower))
    return Solutions.concat(parts)


def _solutions(
    problem: Problem, z: np.ndarray, objective: np.ndarray, converged: np.ndarray, iterations: np.ndarray,
    lower: np.ndarray,
) -> Solutions:
    """z -> Solutions in the solver's terms: theta = (epsilon, a~_i), 0 where a log-coefficient is at its floor."""
    p = 1 + problem.n_factors
    theta = np.where(z[:, :p] <= lower[:p], 0.0, np.exp(z[:, :p]))
    return Solutions(z[:, p:].copy(), theta, objective, converged, iterations)


def _as_z(problem: Problem, solutions: Solutions, config: ScalingFitConfig) -> np.ndarray:
    """Solutions -> z (the inverse of _solutions; a coefficient of 0 goes back to its floor)."""
    lower, _ = _box(problem, config)
    p = 1 + problem.n_factors
    with np.errstate(divide="ignore"):
        logs = np.maximum(np.log(solutions.theta), lower[:p])
    return np.concatenate([logs, solutions.alpha], axis=1)


def fit_point(problem: Problem, config: ScalingFitConfig, rng: np.random.Generator) -> PointFit:
    """Full-data fit: score the start grid, L-BFGS from its n_starts best points, keep the best.

    `rng` is unused (the starts are a grid) but kept so both objectives are called alike.
    """
    grid, scores = score_grid(problem, config, problem.weights[None])
    scores = scores[0]
    order = np.argsort(scores, kind="stable")[: config.n_starts]
    omega = np.repeat(problem.weights[None], order.size, axis=0)
    refined = refine(problem, omega, grid[order], config)
    best = int(np.argmin(refined.objective))
    return PointFit(best=refined.take(np.array([best])), starts=refined, grid_objective=float(scores[order[0]]))


def fit_reweighted(problem: Problem, counts: np.ndarray, point: PointFit, config: ScalingFitConfig) -> Solutions:
    """Refit for many row multiplicities (bootstrap resamples, leave-one-out): counts (M, n).

    Each refit starts from the best, on its own weights, of the full-data fit's refined starts (with
    resample_grid_points < 2: from the full-data optimum alone), then runs L-BFGS.
    """
    omega = counts * problem.weights[None, :]
    candidates = _as_z(problem, point.starts if config.resample_grid_points >= 2 else point.best, config)
    if candidates.shape[0] > 1:
        start = candidates[np.argmin(omega @ _huber_terms(problem, candidates, config.huber_delta), axis=1)]
    else:
        start = np.repeat(candidates, omega.shape[0], axis=0)
    return refine(problem, omega, start, config)
