"""The fit objective: `wls` (the default) and `huber-log` (Chinchilla's Approach 3) on the same law.

huber-log resists outlying runs that pull least squares; on the Chinchilla runs as Epoch AI selected
them it reproduces Epoch's published estimates; both objectives give the same result type with
bootstrap intervals; a bad objective name is refused naming the field.
"""

import itertools
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from hjepa_core.cli.fit import read_csv_table
from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling import FitInputError, fit_scaling_law, power_law_sum
from hjepa_core.scaling.huber_log import chinchilla_approach3_objective, huber
from hjepa_core.scaling.synthetic import EQ15_EXAMPLE, simulate_runs

CHINCHILLA = Path(__file__).resolve().parents[1] / "data" / "chinchilla_approach3.csv"
EPOCH = {"epsilon": 1.82, "alpha_N": 0.35, "alpha_D": 0.37}  # Besiroglu et al. 2024, Table 1

# A loss surface like Chinchilla's, 36 runs over a 6 x 6 grid of N and D.
TRUTH = {"epsilon": 1.7, "a_N": 400.0, "a_D": 1500.0, "alpha_N": 0.34, "alpha_D": 0.36}


def _fit(table, objective, n_bootstrap=0, **kwargs):
    config = ScalingFitConfig(objective=objective, n_bootstrap=n_bootstrap, leave_one_out=False, seed=0)
    return fit_scaling_law(table, "loss", ("N", "D"), transform="x", config=config, **kwargs)


def _loss_table(outliers: int, seed: int = 0) -> dict:
    x = np.array(list(itertools.product(np.geomspace(1e7, 1e10, 6), np.geomspace(1e9, 3e11, 6))))
    a = np.array([TRUTH["a_N"], TRUTH["a_D"]])
    y = power_law_sum(x, TRUTH["epsilon"], a, np.array([TRUTH["alpha_N"], TRUTH["alpha_D"]]))
    rng = np.random.default_rng(seed)
    loss = y * np.exp(rng.normal(0.0, 0.005, y.size))  # 0.5 % noise on the log scale
    loss[rng.choice(y.size, outliers, replace=False)] *= 1.3  # runs hit by an instability: 30 % worse
    return {"N": x[:, 0], "D": x[:, 1], "loss": loss}


def _exponent_error(fit) -> float:
    return max(abs(fit.value(f"alpha_{f}") - TRUTH[f"alpha_{f}"]) for f in ("N", "D"))


def test_huber_log_recovers_the_exponents_where_outliers_pull_wls():
    table = _loss_table(outliers=4)
    robust, squares = _fit(table, "huber-log"), _fit(table, "wls")
    assert _exponent_error(robust) < 0.03
    assert robust.value("epsilon") == pytest.approx(TRUTH["epsilon"], abs=0.05)
    assert _exponent_error(squares) > 0.1  # four bad runs of 36 move least squares' exponents far
    assert robust.convergence["converged"] and robust.convergence["n_at_best"] >= 2


def test_without_outliers_both_objectives_recover_the_law():
    table = _loss_table(outliers=0)
    for objective in ("huber-log", "wls"):
        assert _exponent_error(_fit(table, objective)) < 0.03, objective


def test_huber_log_reproduces_epoch_ais_chinchilla_estimates():
    fit = _fit(read_csv_table(CHINCHILLA), "huber-log", n_bootstrap=40)
    assert fit.data.n_points == 240
    assert fit.value("epsilon") == pytest.approx(EPOCH["epsilon"], abs=0.05)
    assert fit.value("alpha_D") == pytest.approx(EPOCH["alpha_D"], abs=0.03)
    assert fit.value("alpha_N") == pytest.approx(EPOCH["alpha_N"], abs=0.03)
    for name in ("epsilon", "alpha_N", "alpha_D"):
        est = fit.params[name]
        assert est.lo < est.value < est.hi, name
    assert fit.to_dict()["method"].startswith("Chinchilla Approach 3")
    assert fit.to_dict()["config"]["objective"] == "huber-log"


def test_both_objectives_give_intervals_and_the_same_result_shape():
    table = simulate_runs(EQ15_EXAMPLE, 60, 400, np.random.default_rng(1))  # Eq. 15: P, D, L
    fits = {}
    for objective in ("wls", "huber-log"):
        config = ScalingFitConfig(objective=objective, n_bootstrap=30, leave_one_out=True, seed=0)
        fits[objective] = fit_scaling_law(table, episodes="episodes", config=config)
    wls, robust = fits["wls"].to_dict(), fits["huber-log"].to_dict()
    assert set(wls) == set(robust) and set(wls["params"]) == set(robust["params"])
    for name, est in robust["params"].items():
        assert est["identified"] and est["lo"] <= est["value"] <= est["hi"], name
    assert robust["n_bootstrap"] == 30 and robust["loo_rmse"] is not None
    assert robust["convergence"]["bootstrap_converged_fraction"] >= 0.95


def test_the_objective_field_is_validated_by_name():
    assert ScalingFitConfig().objective == "wls"
    with pytest.raises(ValidationError, match="objective"):
        ScalingFitConfig(objective="huber")
    with pytest.raises(ValidationError, match="huber_delta"):
        ScalingFitConfig(huber_delta=0.0)


def test_huber_log_refuses_a_target_that_reaches_zero():
    table = _loss_table(outliers=0)
    table["loss"][0] = 0.0
    with pytest.raises(FitInputError, match="huber-log.*wls"):
        _fit(table, "huber-log")


def test_the_objective_and_its_gradient():
    rng = np.random.default_rng(0)
    log_x, log_y = rng.normal(size=(20, 2)), rng.normal(0.5, 0.1, 20)
    omega = rng.uniform(0.5, 2.0, (3, 20))
    z = rng.normal(0.0, 0.5, (3, 5))
    value, grad = chinchilla_approach3_objective(z, log_x, log_y, omega, delta=0.05)
    step = 1e-6
    for j in range(5):
        dz = np.zeros_like(z)
        dz[:, j] = step
        numeric = (chinchilla_approach3_objective(z + dz, log_x, log_y, omega, 0.05)[0]
                   - chinchilla_approach3_objective(z - dz, log_x, log_y, omega, 0.05)[0]) / (2 * step)
        np.testing.assert_allclose(grad[:, j], numeric, rtol=1e-5, atol=1e-9)
    assert huber(np.array([0.5e-3]), 1e-3)[0] == pytest.approx(0.125e-6)  # quadratic core
    assert huber(np.array([-3e-3]), 1e-3)[0] == pytest.approx(2.5e-6)  # linear tail
