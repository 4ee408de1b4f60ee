"""A factor seen at two values cannot pin its coefficient and exponent: the result says so."""

import numpy as np
import pytest

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling import fit_scaling_law
from hjepa_core.scaling.synthetic import TrueLaw, simulate_runs

TWO_LEVEL_L = TrueLaw(
    levels={"P": (1e6, 3e6, 1e7, 3e7, 1e8), "D": (1e4, 3e4, 1e5, 2e5), "L": (1, 2)},
    epsilon=0.05,
    coefficients=(10.0, 2.0, 0.3),
    exponents=(0.3, 0.25, 1.0),
)


@pytest.fixture(scope="module")
def fit():
    table = simulate_runs(TWO_LEVEL_L, 200, 1000, np.random.default_rng(0))
    return fit_scaling_law(table, episodes="episodes", config=ScalingFitConfig(n_bootstrap=100, leave_one_out=False))


def test_warning_fires_for_a_two_valued_factor(fit):
    assert any(w.startswith("unidentified: factor L has 2 distinct values") for w in fit.warnings)
    for name in ("a_L", "alpha_L", "epsilon"):
        est = fit.params[name]
        assert not est.identified
        assert est.value is None and est.lo is None and est.hi is None
        assert "L" in est.note
    d = fit.to_dict()["params"]["alpha_L"]
    assert d["identified"] is False and d["value"] is None


def test_the_other_factors_and_the_two_level_effect_stay_identified(fit):
    for name in ("a_P", "a_D", "alpha_P", "alpha_D"):
        assert fit.params[name].identified and fit.params[name].value is not None
    true_effect = 0.3 * (1 - 2**-1.0)
    effect = fit.effects["L"]
    assert effect.identified
    assert effect.lo <= true_effect <= effect.hi
    assert effect.value == pytest.approx(true_effect, rel=0.1)


def test_predictions_at_an_unobserved_level_are_flagged(fit):
    inside = fit.predict({"P": [1e7], "D": [1e5], "L": [2]})
    assert inside.warnings == []
    outside = fit.predict({"P": [1e7], "D": [1e5], "L": [1.5]})
    assert any(w.startswith("not identified: L") for w in outside.warnings)


def test_three_levels_are_enough():
    law = TrueLaw(levels={"P": (1, 3, 10), "D": (1, 4, 16)}, epsilon=0.1, coefficients=(0.3, 0.2), exponents=(0.5, 0.7))
    table = simulate_runs(law, 45, 1000, np.random.default_rng(1))
    fit = fit_scaling_law(table, factors=["P", "D"], config=ScalingFitConfig(n_bootstrap=0, leave_one_out=False))
    assert all(est.identified for est in fit.params.values())
    assert not any("unidentified" in w for w in fit.warnings)
