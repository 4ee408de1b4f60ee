"""The solver: variable projection fit of y = epsilon + sum_i a_i x_i^-alpha_i (Eq. 15, see law.py).

For fixed exponents alpha the model is linear in theta = (epsilon, a_1..a_k), so theta is solved
exactly by non-negative least squares (epsilon >= 0, a_i >= 0); only the k exponents are searched:
1. a log-spaced grid over the exponent box, all candidates at once (weighted Gram sums shared
   across candidates, batched exact NNLS);
2. Levenberg-Marquardt on u = log(alpha) from several starts, with Kaufman's variable-projection
   Jacobian, bounded to the box (alpha_i > 0 always).

Everything is batched over "problems": one problem is one set of row weights omega (n,). The full
data is one problem; a bootstrap resample or a leave-one-out refit is another set of weights
(row weight x how often the row was drawn), so a thousand refits are a few array operations.

Factors are scaled by their geometric mean inside the fit (x~ = x / x_ref) so features are O(1);
coefficients are reported in the table's own units, a_i = a~_i * x_ref^alpha_i.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling.inputs import FitData
from hjepa_core.scaling.nnls import batched_solve, nnls_normal

CHUNK_ELEMENTS = 2_000_000  # problems x rows per batch: bounds memory at a few hundred MB
GRID_CHUNK_PROBLEMS = 200_000  # NNLS problems per batched grid evaluation
LM_DAMPING_INIT = 1e-3
LM_DAMPING_MAX = 1e12  # no descent even for a tiny step: a (possibly kinked) local minimum
KINK_FRACTION = 0.05  # a coefficient this close (in step fractions) to 0 is treated as at 0
AT_BEST_RTOL = 1e-6  # a start "reached the best" if its objective is within this of the best


@dataclass(frozen=True)
class Problem:
    """The data in the fit's internal units: log(x / x_ref), y, base weights, log-exponent box."""

    log_x: np.ndarray  # (n, k)
    log_ref: np.ndarray  # (k,) log of the geometric mean of each factor
    y: np.ndarray  # (n,)
    weights: np.ndarray  # (n,)
    log_bounds: tuple[float, float]

    @classmethod
    def from_data(cls, data: FitData, config: ScalingFitConfig) -> Problem:
        log_x = np.log(data.x)
        log_ref = log_x.mean(axis=0)
        lo, hi = config.alpha_bounds
        return cls(log_x - log_ref, log_ref, data.y, data.weights, (float(np.log(lo)), float(np.log(hi))))

    @property
    def n_factors(self) -> int:
        return self.log_x.shape[1]

    def original_params(self, theta: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        """(epsilon, a~, alpha) in internal units -> (epsilon, a, alpha) in the table's units, batched."""
        a = theta[..., 1:] * np.exp(alpha * self.log_ref)
        return np.concatenate([theta[..., :1], a, alpha], axis=-1)


@dataclass
class Solutions:
    """Fits of a batch of problems: exponents, linear coefficients (internal units), objective."""

    alpha: np.ndarray  # (M, k)
    theta: np.ndarray  # (M, 1 + k)
    objective: np.ndarray  # (M,) weighted residual sum of squares
    converged: np.ndarray  # (M,) bool
    iterations: np.ndarray  # (M,) int

    def take(self, idx: np.ndarray) -> Solutions:
        return Solutions(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))

    @staticmethod
    def concat(parts: list[Solutions]) -> Solutions:
        return Solutions(*(np.concatenate([getattr(p, f) for p in parts]) for f in Solutions.__dataclass_fields__))


def design(log_x: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Columns [1, x~_1^-alpha_1, ..., x~_k^-alpha_k] per problem: alpha (M, k) -> (M, n, 1 + k)."""
    phi = np.exp(-alpha[:, None, :] * log_x[None])
    return np.concatenate([np.ones(phi.shape[:2] + (1,)), phi], axis=2)


@dataclass
class _State:
    """One evaluation of the exponents of a batch of problems, reduced to small matrices.

    `sums` is the weighted Gram matrix of [A, Psi, y] with A the design, Psi_i = log x~_i * x~_i^-alpha_i
    (the derivative of A's column i in -alpha_i): every quantity of an LM step is a block of it, so the
    n rows are touched once per evaluation.
    """

    sums: np.ndarray  # (M, q, q), q = 2 + 2k
    theta: np.ndarray  # (M, p), p = 1 + k
    active: np.ndarray  # (M, p)
    objective: np.ndarray  # (M,)

    def take(self, idx: np.ndarray) -> _State:
        return _State(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))

    def assign(self, idx: np.ndarray, other: _State, mask: np.ndarray) -> None:
        for field in self.__dataclass_fields__:
            getattr(self, field)[idx] = getattr(other, field)[mask]


def _evaluate(problem: Problem, omega: np.ndarray, alpha: np.ndarray) -> _State:
    """For fixed exponents, the NNLS coefficients of each problem, its objective and its sums."""
    a = design(problem.log_x, alpha)
    psi = a[:, :, 1:] * problem.log_x[None]
    f = np.concatenate([a, psi, np.broadcast_to(problem.y[None, :, None], a.shape[:2] + (1,))], axis=2)
    sums = (f * omega[:, :, None]).transpose(0, 2, 1) @ f
    p = a.shape[2]
    sol = nnls_normal(sums[:, :p, :p], sums[:, :p, -1], sums[:, -1, -1])
    # the objective from the residuals, not from the sums: no cancellation, so LM can converge tightly
    residual = problem.y - np.einsum("mnp,mp->mn", a, sol.theta)
    return _State(sums, sol.theta, sol.active, np.einsum("mn,mn->m", omega, residual**2))


def exponent_grid(problem: Problem, points_per_factor: int) -> np.ndarray:
    """Every combination of log-spaced exponent values over the box: (points^k, k)."""
    values = np.exp(np.linspace(*problem.log_bounds, points_per_factor))
    return np.array(list(itertools.product(values, repeat=problem.n_factors)))


def grid_search(problem: Problem, omega: np.ndarray, candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Best of the candidate exponent vectors (C, k) for each problem: (alpha (M, k), objective (M,)).

    The weighted Gram entries of every candidate are sums over rows of products of basis columns
    x~_f^-value (one per factor and distinct value); they are computed once for all candidates as
    omega @ products, then gathered per candidate and solved by batched NNLS.
    """
    n, k = problem.log_x.shape
    # basis column 0 is the intercept, then one column per (factor, distinct candidate value)
    columns, cols = [np.ones((n, 1))], [np.zeros((candidates.shape[0], 1), int)]
    offset = 1
    for f in range(k):
        values, index = np.unique(candidates[:, f], return_inverse=True)
        columns.append(np.exp(-problem.log_x[:, f : f + 1] * values[None, :]))
        cols.append(offset + index.reshape(-1, 1))
        offset += values.size
    basis, cols = np.concatenate(columns, axis=1), np.concatenate(cols, axis=1)  # (n, B), (C, 1 + k)
    # each candidate's Gram entry (i, j) is the pair (cols[i], cols[j]) of basis columns
    pairs, pair_index = np.unique(
        np.sort(np.stack(np.broadcast_arrays(cols[:, :, None], cols[:, None, :]), axis=-1), axis=-1).reshape(-1, 2),
        axis=0,
        return_inverse=True,
    )
    pair_index = pair_index.reshape(cols.shape[0], k + 1, k + 1)
    pair_sums = omega @ (basis[:, pairs[:, 0]] * basis[:, pairs[:, 1]])  # (M, n_pairs)
    rhs_sums = omega @ (basis * problem.y[:, None])  # (M, B)
    yy = omega @ problem.y**2
    m = omega.shape[0]
    best_obj = np.full(m, np.inf)
    best = np.zeros(m, int)
    per_chunk = max(1, GRID_CHUNK_PROBLEMS // m)
    for start in range(0, cols.shape[0], per_chunk):
        block = slice(start, start + per_chunk)
        c = cols[block].shape[0]
        gram = pair_sums[:, pair_index[block]].reshape(m * c, k + 1, k + 1)
        rhs = rhs_sums[:, cols[block]].reshape(m * c, k + 1)
        obj = nnls_normal(gram, rhs, np.repeat(yy, c)).objective.reshape(m, c)
        arg = obj.argmin(axis=1)
        better = obj[np.arange(m), arg] < best_obj
        best_obj = np.where(better, obj[np.arange(m), arg], best_obj)
        best = np.where(better, start + arg, best)
    return candidates[best], best_obj


def _gauss_newton(
    sums: np.ndarray, theta: np.ndarray, active: np.ndarray, alpha: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Newton matrix, gradient and coefficient sensitivity in u = log(alpha) (batched).

    Kaufman's variable-projection Jacobian: J_i = -a_i alpha_i Psi_i with the part the active linear
    coefficients can absorb projected out, so the matrix is J'WJ - (A'WJ)' (A'WA)^-1 (A'WJ) on the
    active columns. `sensitivity` is d theta / d u along that absorption (theta moves by -sensitivity @ step).
    """
    p = theta.shape[1]
    scale_j = -theta[:, 1:] * alpha  # J_i = scale_j[i] * Psi_i
    cross = sums[:, :p, p:-1] * scale_j[:, None, :] * active[:, :, None]  # A'WJ on the active columns
    jj = sums[:, p:-1, p:-1] * scale_j[:, :, None] * scale_j[:, None, :]  # J'WJ
    gram_act = np.where(active[:, :, None] & active[:, None, :], sums[:, :p, :p], 0.0) + np.eye(p) * ~active[:, None, :]
    sensitivity = batched_solve(gram_act, cross)  # (M, p, k)
    hess = jj - cross.transpose(0, 2, 1) @ sensitivity
    # J'Wr with r = y - A theta
    grad = scale_j * (sums[:, p:-1, -1] - np.einsum("mjp,mp->mj", sums[:, p:-1, :p], theta))
    return hess, grad, sensitivity


def _lm_step(
    state: _State, u: np.ndarray, damping: np.ndarray, log_bounds: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """One damped Gauss-Newton step per problem, respecting the exponent box and theta >= 0.

    An exponent at a bound whose step would leave the box is held. The NNLS objective has a kink
    where a coefficient leaves the support; a step that would drive an active coefficient below zero
    is shortened to end at that kink (classic active-set practice), and a coefficient already at the
    kink (less than KINK_FRACTION of the step away) is held at 0 in the model. Without this, LM
    zig-zags across the kink. Returns (step, predicted decrease of the objective).
    """
    lo, hi = log_bounds
    m, k = u.shape
    eye_k = np.eye(k)
    active = state.active.copy()
    for _ in range(active.shape[1] + 1):
        hess, grad, sensitivity = _gauss_newton(state.sums, state.theta, active, np.exp(u))
        held = ((u <= lo) & (grad < 0)) | ((u >= hi) & (grad > 0))
        grad = np.where(held, 0.0, grad)
        hess = np.where(held[:, :, None] | held[:, None, :], 0.0, hess) + eye_k * held[:, None, :]
        diag = np.einsum("mii->mi", hess)
        lm_scale = np.maximum(diag, 1e-12 * np.maximum(diag.max(axis=1, keepdims=True), 1e-300))
        lhs = hess + damping[:, None, None] * lm_scale[:, :, None] * eye_k
        step = batched_solve(lhs, grad)
        change = np.einsum("mpk,mk->mp", sensitivity, step)  # theta moves by -change
        crossing = active & (state.theta < change)
        fraction = np.where(crossing, state.theta / np.where(crossing, change, 1.0), 1.0)
        at_kink = crossing & (fraction < KINK_FRACTION)
        if not at_kink.any():
            step = step * fraction.min(axis=1, keepdims=True)
            break
        active &= ~at_kink
    predicted = 2 * np.einsum("mk,mk->m", step, grad) - np.einsum("mk,mkl,ml->m", step, hess, step)
    return step, predicted


def refine(
    problem: Problem, omega: np.ndarray, alpha0: np.ndarray, max_iter: int, tolerance: float
) -> Solutions:
    """Levenberg-Marquardt on u = log(alpha) in the box, one independent run per problem (batched).

    A run stops when the model's predicted decrease falls below tolerance x objective (converged),
    when damping grows past LM_DAMPING_MAX (converged: no descent direction), or at max_iter.
    """
    lo, hi = problem.log_bounds
    u = np.clip(np.log(alpha0), lo, hi)
    m = u.shape[0]
    state = _evaluate(problem, omega, np.exp(u))
    damping = np.full(m, LM_DAMPING_INIT)
    growth = np.full(m, 2.0)  # Nielsen's rule: damping grows faster after each consecutive rejection
    done = np.zeros(m, bool)
    converged = np.zeros(m, bool)
    iterations = np.zeros(m, int)
    for _ in range(max_iter):
        live = np.flatnonzero(~done)
        if live.size == 0:
            break
        iterations[live] += 1
        current = state.take(live)
        step, predicted = _lm_step(current, u[live], damping[live], problem.log_bounds)
        stationary = predicted <= tolerance * current.objective
        trial_u = np.clip(u[live] + step, lo, hi)
        trial = _evaluate(problem, omega[live], np.exp(trial_u))
        accept = (trial.objective < current.objective) & ~stationary
        u[live[accept]] = trial_u[accept]
        state.assign(live[accept], trial, accept)
        # gain ratio: how much of the predicted decrease the step delivered (Nielsen 1999 damping update)
        gain = (current.objective - trial.objective) / np.maximum(predicted, 1e-300)
        shrink = np.maximum(1.0 / 3.0, 1.0 - (2.0 * np.clip(gain, 0.0, 1.0) - 1.0) ** 3)
        damping[live] = np.where(accept, damping[live] * shrink, damping[live] * growth[live])
        growth[live] = np.where(accept, 2.0, growth[live] * 2.0)
        stop = stationary | (damping[live] > LM_DAMPING_MAX)
        done[live[stop]] = True
        converged[live[stop]] = True
    return Solutions(np.exp(u), state.theta, state.objective, converged, iterations)


def _chunks(m: int, n: int) -> list[slice]:
    per = max(1, CHUNK_ELEMENTS // max(n, 1))
    return [slice(s, s + per) for s in range(0, m, per)]


def refine_many(problem: Problem, omega: np.ndarray, alpha0: np.ndarray, config: ScalingFitConfig) -> Solutions:
    """refine() in memory-bounded chunks of problems."""
    parts = [
        refine(problem, omega[c], alpha0[c], config.max_iter, config.tolerance)
        for c in _chunks(omega.shape[0], omega.shape[1])
    ]
    return Solutions.concat(parts)


@dataclass(frozen=True)
class PointFit:
    """The full-data fit and how its starts agreed."""

    best: Solutions  # one problem
    starts: Solutions  # every start, refined
    grid_objective: float

    @property
    def alpha(self) -> np.ndarray:
        return self.best.alpha[0]

    @property
    def theta(self) -> np.ndarray:
        return self.best.theta[0]

    def convergence(self, factors: tuple[str, ...]) -> dict:
        obj = self.starts.objective
        best = float(self.best.objective[0])
        at_best = obj <= best * (1 + AT_BEST_RTOL) + 1e-300
        alphas = self.starts.alpha[at_best]
        return {
            "converged": bool(self.best.converged[0]),
            "iterations": int(self.best.iterations[0]),
            "objective": best,
            "grid_objective": self.grid_objective,
            "n_starts": int(obj.size),
            "n_converged": int(self.starts.converged.sum()),
            "n_at_best": int(at_best.sum()),
            "objective_spread": float((obj.max() - best) / max(best, 1e-300)),
            "alpha_spread_at_best": {f: float(np.ptp(alphas[:, i])) for i, f in enumerate(factors)},
        }


def grid_points_per_factor(points: int, max_size: int, k: int) -> int:
    """Points per factor so that points^k stays within max_size (at least 2 points)."""
    return max(2, min(points, int(np.floor(max_size ** (1.0 / k) + 1e-9))))


def fit_point(problem: Problem, config: ScalingFitConfig, rng: np.random.Generator) -> PointFit:
    """Full-data fit: grid search, then refinement from the best grid point and random starts."""
    k = problem.n_factors
    omega = problem.weights[None, :]
    grid = exponent_grid(problem, grid_points_per_factor(config.grid_points, config.max_grid_size, k))
    grid_alpha, grid_obj = grid_search(problem, omega, grid)
    random_starts = np.exp(rng.uniform(*problem.log_bounds, size=(config.n_starts - 1, k)))
    starts = np.concatenate([grid_alpha, random_starts])
    refined = refine_many(problem, np.repeat(omega, starts.shape[0], axis=0), starts, config)
    best = int(np.argmin(refined.objective))
    return PointFit(best=refined.take(np.array([best])), starts=refined, grid_objective=float(grid_obj[0]))


def fit_reweighted(problem: Problem, counts: np.ndarray, point: PointFit, config: ScalingFitConfig) -> Solutions:
    """Refit for many row multiplicities (bootstrap resamples, leave-one-out): counts (M, n).

    Each refit starts from the best, on its own weights, of the full-data optimum and a coarse
    global grid of exponents, then refines it.
    """
    m = counts.shape[0]
    omega = counts * problem.weights[None, :]
    candidates = point.alpha[None]
    if config.resample_grid_points >= 2:
        points = grid_points_per_factor(config.resample_grid_points, config.max_resample_grid_size, problem.n_factors)
        candidates = np.concatenate([candidates, exponent_grid(problem, points)])
    start = grid_search(problem, omega, candidates)[0] if candidates.shape[0] > 1 else np.repeat(candidates, m, axis=0)
    return refine_many(problem, omega, start, config)
