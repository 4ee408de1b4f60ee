"""The fitter recovers known laws, respects its constraints, reports convergence, and is reproducible."""

import itertools
import json

import numpy as np
import pytest

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling import fit_data, fit_scaling_law, power_law_sum, prepare_data
from hjepa_core.scaling.synthetic import EQ15_EXAMPLE, TrueLaw, simulate_runs

FAST = ScalingFitConfig(n_bootstrap=0, leave_one_out=False)


def _noiseless(law: TrueLaw) -> dict:
    """Every setting of the grid once, success exactly 1 - y."""
    x = np.array(list(itertools.product(*law.levels.values())), dtype=float)
    y = power_law_sum(x, law.epsilon, np.array(law.coefficients), np.array(law.exponents))
    table = {f: x[:, i] for i, f in enumerate(law.factors)}
    table["success"] = 1.0 - y
    return table


def test_recovers_exact_parameters_without_noise():
    fit = fit_scaling_law(_noiseless(EQ15_EXAMPLE), config=FAST)
    for name, true in EQ15_EXAMPLE.params().items():
        assert fit.value(name) == pytest.approx(true, rel=1e-4), name
    assert fit.r2 == pytest.approx(1.0, abs=1e-9)
    assert fit.convergence["converged"]
    assert fit.warnings == []


def test_recovers_parameters_from_binomial_noise_with_intervals():
    law = EQ15_EXAMPLE
    table = simulate_runs(law, 480, 2000, np.random.default_rng(3))
    fit = fit_scaling_law(table, episodes="episodes", config=ScalingFitConfig(n_bootstrap=300, leave_one_out=False))
    truth = law.params()
    for name, est in fit.params.items():
        assert est.identified
        assert est.lo <= est.value <= est.hi, name
        assert est.lo <= truth[name] <= est.hi, name
    # exponents to within 20 %: the data pin them well at 2000 episodes per run
    for f in law.factors:
        assert fit.value(f"alpha_{f}") == pytest.approx(truth[f"alpha_{f}"], rel=0.2)
    assert fit.convergence["bootstrap_converged_fraction"] == 1.0


def test_constraints_hold_when_a_factor_works_against_the_law():
    # y grows with Q: the best non-negative fit gives Q no effect instead of a negative coefficient
    rng = np.random.default_rng(4)
    p = np.tile([1.0, 2.0, 4.0, 8.0], 5)
    q = np.repeat([1.0, 2.0, 3.0, 4.0, 5.0], 4)
    y = 0.1 + 0.5 * p**-0.7 + 0.01 * q + rng.normal(0, 0.002, p.size)
    fit = fit_scaling_law({"P": p, "Q": q, "y": y}, "y", ["P", "Q"], transform="x", config=FAST)
    assert fit.value("a_Q") == 0.0
    assert any("a_Q = 0" in w for w in fit.warnings)
    assert not fit.params["alpha_Q"].identified and fit.value("alpha_Q") is None  # any exponent fits
    lo, hi = fit.config.alpha_bounds
    assert fit.value("epsilon") >= 0 and fit.value("a_P") > 0
    assert lo <= fit.value("alpha_P") <= hi


def test_epsilon_at_its_bound_zero_is_recovered():
    law = TrueLaw(levels={"P": (1, 2, 4, 8, 16, 32)}, epsilon=0.0, coefficients=(0.8,), exponents=(0.5,))
    fit = fit_scaling_law(_noiseless(law), factors=["P"], config=FAST)
    assert 0.0 <= fit.value("epsilon") < 1e-8
    assert fit.value("alpha_P") == pytest.approx(0.5, rel=1e-5)


def test_convergence_and_spread_across_starts_are_reported():
    fit = fit_scaling_law(simulate_runs(EQ15_EXAMPLE, 120, 200, np.random.default_rng(5)), config=FAST)
    conv = fit.convergence
    assert conv["converged"] and conv["n_starts"] == FAST.n_starts
    assert 1 <= conv["n_at_best"] <= conv["n_starts"]
    assert conv["objective"] <= conv["grid_objective"]  # refinement improves on the grid
    assert conv["objective_spread"] >= 0
    assert set(conv["alpha_spread_at_best"]) == set(EQ15_EXAMPLE.factors)


def test_same_seed_same_fit_and_the_seed_moves_only_the_intervals():
    table = simulate_runs(EQ15_EXAMPLE, 90, 200, np.random.default_rng(6))
    cfg = ScalingFitConfig(n_bootstrap=100, leave_one_out=False, seed=1)
    a = fit_scaling_law(table, episodes="episodes", config=cfg).to_dict()
    b = fit_scaling_law(table, episodes="episodes", config=cfg).to_dict()
    assert a == b
    c = fit_scaling_law(table, episodes="episodes", config=cfg.model_copy(update={"seed": 2})).to_dict()
    assert c["params"]["alpha_P"]["value"] == pytest.approx(a["params"]["alpha_P"]["value"], rel=1e-6)
    assert c["params"]["alpha_P"]["lo"] != a["params"]["alpha_P"]["lo"]


def test_information_weights_follow_the_binomial_variance():
    table = {"P": [1.0, 2.0, 3.0, 4.0], "success": [0.5, 0.5, 0.9, 1.0], "n": [20.0, 500.0, 100.0, 100.0]}
    data = prepare_data(table, "success", ["P"], transform="1-x", episodes="n")
    raw = np.array([20 / 0.25, 500 / 0.25, 100 / 0.09, 100 / (0.01 * 0.99)])  # last: floored at rate 0.01
    np.testing.assert_allclose(data.weights, raw / raw.mean())
    # a rate of 0 over 20 episodes is floored at 1/(2n) = 0.025, not at rate_floor
    zero_of_20 = {"P": [1.0, 2.0, 3.0, 4.0], "s": [1.0, 0.5, 0.5, 0.5], "n": [20.0] * 4}
    small = prepare_data(zero_of_20, "s", ["P"], episodes="n")
    assert small.weights[0] / small.weights[1] == pytest.approx(0.25 / (0.025 * 0.975))


def test_weights_change_the_fit_toward_the_informative_runs():
    rng = np.random.default_rng(7)
    law = TrueLaw(levels={"P": (1, 2, 4, 8, 16)}, epsilon=0.1, coefficients=(0.6,), exponents=(0.8,))
    table = simulate_runs(law, 40, 50, rng)
    table["episodes"] = np.where(np.arange(40) % 2 == 0, 5000.0, 50.0)
    table["success"] = np.where(np.arange(40) % 2 == 0, 1 - (0.1 + 0.6 * table["P"] ** -0.8), table["success"])
    weighted = fit_scaling_law(table, factors=["P"], episodes="episodes", config=FAST)
    plain = fit_scaling_law(table, factors=["P"], config=FAST)
    # the exact, heavily weighted half pulls the weighted fit onto the truth
    assert abs(weighted.value("alpha_P") - 0.8) < abs(plain.value("alpha_P") - 0.8)
    assert weighted.value("alpha_P") == pytest.approx(0.8, rel=0.02)


def test_result_is_json_ready():
    fit = fit_scaling_law(
        simulate_runs(EQ15_EXAMPLE, 90, 200, np.random.default_rng(8)),
        episodes="episodes",
        config=ScalingFitConfig(n_bootstrap=50),
    )
    d = json.loads(json.dumps(fit.to_dict(), allow_nan=False))
    assert set(d["params"]) == {"epsilon", "a_P", "a_D", "a_L", "alpha_P", "alpha_D", "alpha_L"}
    assert all(set(v) >= {"value", "lo", "hi"} for v in d["params"].values())
    assert len(d["residuals"]) == len(d["loo_residuals"]) == d["n_points"] == 90
    assert d["n_bootstrap"] == 50 and d["config"]["n_bootstrap"] == 50


def test_fit_data_matches_fit_scaling_law():
    table = simulate_runs(EQ15_EXAMPLE, 60, 200, np.random.default_rng(9))
    data = prepare_data(table, "success", ("P", "D", "L"), transform="1-x")
    np.testing.assert_allclose(fit_data(data, FAST).point, fit_scaling_law(table, config=FAST).point)


def test_a_table_where_almost_every_run_failed_fits_instead_of_crashing():
    """Regression: seven of eight runs at 0 % made some bootstrap draws flat in every direction, and the
    Levenberg-Marquardt system singular (numpy.linalg.LinAlgError out of `hjepa demo`)."""
    table = {
        "success": [0.0] * 7 + [0.25],
        "episodes": [4.0] * 8,
        "P": [40_708] * 3 + [257_924] * 3 + [147_460] * 2,
        "D": [10, 20, 40, 10, 20, 40, 20, 40],
        "L": [2] * 6 + [1, 1],
    }
    fit = fit_scaling_law(table, target="success", factors=("P", "D", "L"), episodes="episodes").to_dict()
    assert fit["n_points"] == 8
    assert all(np.isfinite(est["value"]) for est in fit["params"].values() if est["value"] is not None)
