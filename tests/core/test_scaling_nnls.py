import numpy as np
from scipy.optimize import nnls

from hjepa_core.scaling.nnls import nnls_normal


def _normal(a, y):
    return a.transpose(0, 2, 1) @ a, np.einsum("mnp,mn->mp", a, y), (y**2).sum(axis=1)


def test_matches_scipy_on_random_problems():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(300, 25, 4))
    y = rng.normal(size=(300, 25))
    sol = nnls_normal(*_normal(a, y))
    for i in range(300):
        ref, res = nnls(a[i], y[i])
        np.testing.assert_allclose(sol.theta[i], ref, atol=1e-9)
        np.testing.assert_allclose(sol.objective[i], res**2, rtol=1e-9, atol=1e-12)
    assert (sol.theta >= 0).all()
    assert ((sol.theta == 0).sum(axis=1) > 0).mean() > 0.5  # the bounds were actually exercised


def test_interior_solution_equals_least_squares():
    rng = np.random.default_rng(1)
    a = np.abs(rng.normal(size=(1, 40, 3))) + 0.1
    theta = np.array([0.5, 1.0, 2.0])
    y = a[0] @ theta
    sol = nnls_normal(*_normal(a, y[None]))
    np.testing.assert_allclose(sol.theta[0], theta, rtol=1e-6)
    assert sol.active[0].all()


def test_badly_scaled_and_nearly_collinear_columns():
    # an intercept next to x^-0.01 (almost constant) next to x^-3 (spanning decades), as in the fit
    x = np.geomspace(0.1, 10, 30)
    a = np.stack([np.ones_like(x), x**-0.01, x**-3.0], axis=1)[None]
    y = (0.2 + 0.5 * x**-3.0)[None]
    sol = nnls_normal(*_normal(a, y))
    ref, _ = nnls(a[0], y[0])
    fitted = a[0] @ sol.theta[0]
    np.testing.assert_allclose(fitted, y[0], atol=1e-6)
    assert sol.objective[0] <= np.sum((a[0] @ ref - y[0]) ** 2) + 1e-12
