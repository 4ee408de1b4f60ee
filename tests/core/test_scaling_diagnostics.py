"""R^2, residuals, leave-one-out error and predictions with intervals."""

import numpy as np
import pytest

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling import FitInputError, fit_scaling_law
from hjepa_core.scaling.synthetic import EQ15_EXAMPLE, simulate_runs

TABLE = simulate_runs(EQ15_EXAMPLE, 72, 300, np.random.default_rng(11))


@pytest.fixture(scope="module")
def fit():
    return fit_scaling_law(TABLE, episodes="episodes", config=ScalingFitConfig(n_bootstrap=200))


def test_r2_and_residuals(fit):
    y = 1 - TABLE["success"]
    np.testing.assert_allclose(fit.residuals, y - fit.fitted)
    expected = 1 - np.sum((y - fit.fitted) ** 2) / np.sum((y - y.mean()) ** 2)
    assert fit.r2_unweighted == pytest.approx(expected)
    w = fit.data.weights
    weighted = 1 - np.sum(w * (y - fit.fitted) ** 2) / np.sum(w * (y - np.average(y, weights=w)) ** 2)
    assert fit.r2 == pytest.approx(weighted)
    assert 0 < fit.r2 < 1


@pytest.mark.parametrize("row", [0, 33, 71])
def test_leave_one_out_is_a_refit_without_that_run(fit, row):
    keep = np.arange(72) != row
    without = {k: v[keep] for k, v in TABLE.items()}
    refit = fit_scaling_law(without, episodes="episodes", config=ScalingFitConfig(n_bootstrap=0, leave_one_out=False))
    held_out = refit.predict({f: TABLE[f][row : row + 1] for f in EQ15_EXAMPLE.factors}).value[0]
    assert fit.loo_predictions[row] == pytest.approx(held_out, rel=1e-4)
    # (the refit of the table without the row also renormalises the weights: same fit, other scale)


def test_leave_one_out_error_exceeds_the_in_sample_error(fit):
    assert fit.loo_rmse > fit.rmse
    assert fit.convergence["loo_converged_fraction"] == 1.0


def test_predictions_with_intervals(fit):
    at_data = fit.predict(fit.data.x[:5])
    np.testing.assert_allclose(at_data.value, fit.fitted[:5])
    assert (at_data.lo <= at_data.value).all() and (at_data.value <= at_data.hi).all()
    assert (at_data.hi - at_data.lo > 0).all()
    far = fit.predict({"P": [1e10], "D": [1e5], "L": [2]})
    assert any(w.startswith("extrapolation: P") for w in far.warnings)
    # farther from the data, wider interval
    near = fit.predict({"P": [1e7], "D": [1e5], "L": [2]})
    assert far.hi[0] - far.lo[0] > near.hi[0] - near.lo[0]
    assert set(near.to_dict()) == {"points", "value", "lo", "hi", "warnings"}


def test_prediction_input_is_checked(fit):
    with pytest.raises(FitInputError, match=r"lack factor\(s\) \['L'\]"):
        fit.predict({"P": [1e7], "D": [1e5]})
    with pytest.raises(FitInputError, match="positive"):
        fit.predict({"P": [0.0], "D": [1e5], "L": [1]})
