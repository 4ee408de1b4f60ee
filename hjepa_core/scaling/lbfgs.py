"""Batched, box-bounded L-BFGS: many independent small minimisations advanced together in numpy.

A bootstrap or leave-one-out refit is one more problem of the same size (the data with other row
weights), so a thousand refits are one loop over arrays of shape (M, p) rather than a thousand scipy
calls. Each problem keeps its own history, line search and stopping decision; nothing is shared
between problems but the loop.

Per iteration and problem: the two-loop recursion (Nocedal & Wright 2006, Algorithm 7.4) over the
last MEMORY pairs turns the gradient into a direction; variables at a bound whose gradient pushes
them out are held (the projected gradient, as L-BFGS-B does); a backtracking Armijo search along the
direction, projected onto the box, picks the step. A pair enters the history only when it has
positive curvature. A problem stops as converged when its objective falls by less than
`tolerance` x |objective| in a step, when its projected gradient vanishes, or when even steepest
descent finds no decrease down to the smallest step (a kink of a non-smooth objective such as the
Huber loss); it stops unconverged at max_iter.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

MEMORY = 10  # curvature pairs kept per problem
ARMIJO = 1e-4  # sufficient-decrease constant of the line search
MAX_HALVINGS = 40  # backtracking steps before a line search gives up (step 2^-40 of the first)
CURVATURE_EPS = 1e-12  # a pair with s'y <= this x |s| |y| is not stored
GRADIENT_ATOL = 1e-14  # projected-gradient norm regarded as zero

# f(x, idx) -> (objective (m,), gradient (m, p)) for the problems idx (m,) at points x (m, p)
ObjectiveGrad = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class LBFGSResult:
    x: np.ndarray  # (M, p)
    objective: np.ndarray  # (M,)
    converged: np.ndarray  # (M,) bool
    iterations: np.ndarray  # (M,) int


def _projected_gradient(x: np.ndarray, g: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The gradient with the components that push a variable out of the box (at its bound) zeroed."""
    held = ((x <= lower) & (g > 0)) | ((x >= upper) & (g < 0))
    return np.where(held, 0.0, g)


def _two_loop(g: np.ndarray, s: np.ndarray, y: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """-H g for each problem from its stored pairs s, y (M, MEMORY, p), newest last; valid (M, MEMORY)."""
    sy = np.einsum("mjp,mjp->mj", s, y)
    rho = np.where(valid, 1.0 / np.where(valid, sy, 1.0), 0.0)
    q = g.copy()
    coef = np.zeros(valid.shape)
    for j in range(s.shape[1] - 1, -1, -1):
        coef[:, j] = rho[:, j] * np.einsum("mp,mp->m", s[:, j], q)
        q -= coef[:, j, None] * y[:, j]
    newest = valid[:, -1]
    yy = np.einsum("mp,mp->m", y[:, -1], y[:, -1])
    gamma = np.where(newest, sy[:, -1] / np.where(newest, yy, 1.0), 1.0)
    r = gamma[:, None] * q
    for j in range(s.shape[1]):
        beta = rho[:, j] * np.einsum("mp,mp->m", y[:, j], r)
        r += (coef[:, j] - beta)[:, None] * s[:, j]
    return -r


def minimize_lbfgs(
    fun: ObjectiveGrad,
    x0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    max_iter: int,
    tolerance: float,
) -> LBFGSResult:
    """Minimise M independent problems from x0 (M, p) within the box [lower, upper] (each (p,) or (M, p))."""
    m, p = x0.shape
    lower = np.broadcast_to(lower, (m, p))
    upper = np.broadcast_to(upper, (m, p))
    x = np.clip(x0, lower, upper).astype(float)
    f, g = fun(x, np.arange(m))
    s_hist = np.zeros((m, MEMORY, p))
    y_hist = np.zeros((m, MEMORY, p))
    valid = np.zeros((m, MEMORY), bool)
    done = np.zeros(m, bool)
    converged = np.zeros(m, bool)
    iterations = np.zeros(m, int)
    for _ in range(max_iter):
        live = np.flatnonzero(~done)
        if live.size == 0:
            break
        iterations[live] += 1
        xl, fl, gl = x[live], f[live], g[live]
        pg = _projected_gradient(xl, gl, lower[live], upper[live])
        flat = np.linalg.norm(pg, axis=1) <= GRADIENT_ATOL
        direction = _two_loop(pg, s_hist[live], y_hist[live], valid[live])
        direction = np.where(pg == 0.0, 0.0, direction)
        slope = np.einsum("mp,mp->m", direction, pg)
        # no history, or not a descent direction: steepest descent, scaled to a unit first step
        steepest = ~valid[live].any(axis=1) | (slope >= 0)
        scale = 1.0 / np.maximum(np.linalg.norm(pg, axis=1), 1e-300)
        direction = np.where(steepest[:, None], -pg * scale[:, None], direction)
        step, f_new, g_new, found = _line_search(fun, live, xl, fl, gl, direction, lower[live], upper[live])
        # a failed search along the L-BFGS direction drops the history: steepest descent next time
        valid[live[~found & ~steepest]] = False
        stuck = ~found & steepest
        moved = live[found]
        s_new, y_new = step[found] - xl[found], g_new[found] - gl[found]
        x[moved], f[moved], g[moved] = step[found], f_new[found], g_new[found]
        curvature = np.einsum("mp,mp->m", s_new, y_new)
        keep = curvature > CURVATURE_EPS * np.linalg.norm(s_new, axis=1) * np.linalg.norm(y_new, axis=1)
        stored = moved[keep]
        s_hist[stored] = np.roll(s_hist[stored], -1, axis=1)
        y_hist[stored] = np.roll(y_hist[stored], -1, axis=1)
        valid[stored] = np.roll(valid[stored], -1, axis=1)
        s_hist[stored, -1], y_hist[stored, -1], valid[stored, -1] = s_new[keep], y_new[keep], True
        small = np.zeros(live.size, bool)
        small[found] = (fl[found] - f_new[found]) <= tolerance * np.maximum(np.abs(fl[found]), 1e-300)
        stop = flat | stuck | small
        done[live[stop]] = True
        converged[live[stop]] = True
    return LBFGSResult(x, f, converged, iterations)


def _line_search(
    fun: ObjectiveGrad,
    idx: np.ndarray,
    x: np.ndarray,
    f: np.ndarray,
    g: np.ndarray,
    direction: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Backtracking Armijo search on the projected path clip(x + t d), t = 1, 1/2, ... (batched).

    Returns (new points, their objectives, their gradients, found (bool per problem)); where no step
    decreased the objective enough, the old point is returned with found False.
    """
    n = x.shape[0]
    out_x, out_f, out_g = x.copy(), f.copy(), g.copy()
    found = np.zeros(n, bool)
    searching = np.arange(n)
    t = np.ones(n)
    for _ in range(MAX_HALVINGS):
        if searching.size == 0:
            break
        trial = np.clip(x[searching] + t[searching, None] * direction[searching], lower[searching], upper[searching])
        f_t, g_t = fun(trial, idx[searching])
        decrease = np.einsum("mp,mp->m", g[searching], trial - x[searching])
        ok = np.isfinite(f_t) & (f_t <= f[searching] + ARMIJO * decrease) & (f_t < f[searching])
        hit = searching[ok]
        out_x[hit], out_f[hit], out_g[hit], found[hit] = trial[ok], f_t[ok], g_t[ok], True
        searching = searching[~ok]
        t[searching] *= 0.5
    return out_x, out_f, out_g, found
