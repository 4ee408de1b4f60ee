"""Batched exact non-negative least squares on normal equations, for a handful of unknowns.

min_theta>=0  theta' G theta - 2 b' theta + yy   (G = A' W A, b = A' W y, yy = y' W y)

The optimum is the unconstrained least-squares solution on its own support, so trying every
support (2^p subsets of p unknowns) and keeping the best non-negative one is exact; a problem stops
early at the first support that passes the optimality (KKT) test. With p <= 7
that is a few batched small solves, far faster than a Python loop over scipy's nnls when a fit
needs it for a million exponent candidates.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

MAX_UNKNOWNS = 7  # 2^7 supports; beyond this enumeration stops being cheap
RIDGE = 1e-11  # relative to the unit diagonal after scaling; keeps near-collinear supports solvable
KKT_RTOL = 1e-9  # slack on the optimality test of the left-out unknowns


@dataclass(frozen=True)
class NNLSSolution:
    theta: np.ndarray  # (N, p), all >= 0
    objective: np.ndarray  # (N,) weighted residual sum of squares at theta
    active: np.ndarray  # (N, p) bool, theta > 0


def batched_solve(matrices: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """matrices (N, p, p) x = rhs, with rhs (N, p) or (N, p, k). A singular batch member (a bootstrap draw in
    which two columns coincide, or whose objective is flat in some direction) gets the least-squares,
    minimum-norm solution."""
    vector = rhs.ndim == matrices.ndim - 1
    b = rhs[..., None] if vector else rhs
    try:
        x = np.linalg.solve(matrices, b)
    except np.linalg.LinAlgError:
        x = np.linalg.pinv(matrices) @ b
    return x[..., 0] if vector else x


def nnls_normal(gram: np.ndarray, rhs: np.ndarray, yy: np.ndarray) -> NNLSSolution:
    """Solve a batch of NNLS problems given as normal equations: gram (N,p,p), rhs (N,p), yy (N,).

    Order of supports: the full one; then, per problem, the positive part of the full solution
    (often the answer); then every other support, largest first, for the problems still open.
    """
    n_problems, p = rhs.shape
    if p > MAX_UNKNOWNS:
        raise ValueError(f"nnls_normal supports at most {MAX_UNKNOWNS} unknowns, got {p}")
    # Jacobi scaling: columns of very different magnitude (x^-alpha spans decades) share one ridge.
    diag = np.einsum("nii->ni", gram)
    scale = np.where(diag > 0, np.sqrt(np.where(diag > 0, diag, 1.0)), 1.0)
    g = gram / (scale[:, :, None] * scale[:, None, :])
    b = rhs / scale
    yy = np.asarray(yy, dtype=float)
    best_obj = yy.copy()  # the empty support: theta = 0
    best_theta = np.zeros((n_problems, p))
    kkt_tol = KKT_RTOL * (1.0 + np.abs(b).max(axis=1))

    def attempt(support: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Least squares on one support for the given problems; keeps improvements.

        Returns (solution on the support, which rows it proves optimal). A non-negative solution whose
        left-out unknowns would not decrease the objective (KKT: gradient >= 0 there) is the optimum.
        """
        sub_g = g[rows[:, None, None], support[None, :, None], support[None, None, :]]
        sub_b = b[rows[:, None], support[None, :]]
        theta_s = batched_solve(sub_g + RIDGE * np.eye(support.size), sub_b)
        # objective = yy - 2 b'theta + theta' G theta on the support (exact even with the ridge)
        quad = np.einsum("ni,nij,nj->n", theta_s, sub_g, theta_s)
        obj = yy[rows] - 2.0 * np.einsum("ni,ni->n", sub_b, theta_s) + quad
        feasible = (theta_s >= 0).all(axis=1)
        better = feasible & (obj < best_obj[rows])
        best_obj[rows[better]] = obj[better]
        best_theta[rows[better]] = 0.0
        best_theta[rows[better][:, None], support[None, :]] = theta_s[better]
        out = np.setdiff1d(np.arange(p), support)
        grad_out = np.einsum("noi,ni->no", g[rows[:, None, None], out[None, :, None], support[None, None, :]], theta_s)
        grad_out = grad_out - b[rows[:, None], out[None, :]]
        return theta_s, feasible & (grad_out >= -kkt_tol[rows, None]).all(axis=1)

    full = np.arange(p)
    theta_full, optimal = attempt(full, np.arange(n_problems))
    opened = np.flatnonzero(~optimal)
    # the positive part of each open problem's full solution, grouped by that support
    positive = theta_full[opened] > 0
    keys = positive @ (1 << full)
    solved = [np.array([], int)]
    for key in np.unique(keys):
        support = full[positive[np.argmax(keys == key)]]
        if 0 < support.size < p:
            rows = opened[keys == key]
            _, optimal = attempt(support, rows)
            solved.append(rows[optimal])
    todo = np.setdiff1d(opened, np.concatenate(solved), assume_unique=True)
    for size in range(p - 1, 0, -1):
        for support in itertools.combinations(range(p), size):
            if todo.size == 0:
                break
            _, optimal = attempt(np.array(support), todo)
            todo = todo[~optimal]
    theta = best_theta / scale
    return NNLSSolution(theta=theta, objective=np.maximum(best_obj, 0.0), active=theta > 0)
