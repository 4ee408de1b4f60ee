"""Bad input is a clear error naming the problem, never a silent nonsense fit."""

import numpy as np
import pytest
from pydantic import ValidationError

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling import FitInputError, fit_scaling_law

NO_BOOT = ScalingFitConfig(n_bootstrap=0, leave_one_out=False)


def _table(n=12):
    p = np.tile([1.0, 2.0, 4.0, 8.0], n // 4 + 1)[:n]
    d = np.repeat([10.0, 20.0, 40.0], n // 3 + 1)[:n]
    return {"P": p, "D": d, "success": 0.9 - 0.3 * p**-0.5 - 0.2 * d**-0.3, "episodes": np.full(n, 100.0)}


def _fit(table, **kwargs):
    kwargs.setdefault("factors", ["P", "D"])
    return fit_scaling_law(table, config=NO_BOOT, **kwargs)


def test_the_valid_table_fits():
    assert _fit(_table()).r2 > 0.99


def test_too_few_runs_for_the_parameters():
    with pytest.raises(FitInputError, match=r"too few runs: 5 runs for 5 parameters"):
        _fit(_table(5))


def test_too_few_distinct_settings():
    # 12 runs, but P and D move together: only 2 settings, repeated
    t = _table(12)
    t["P"], t["D"] = np.tile([1.0, 2.0], 6), np.tile([10.0, 20.0], 6)
    with pytest.raises(FitInputError, match="too few distinct factor settings: 2 for 5 parameters"):
        _fit(t)


def test_a_factor_that_does_not_vary():
    t = _table()
    t["D"] = np.full(12, 10.0)
    with pytest.raises(FitInputError, match="factor 'D' does not vary"):
        _fit(t)


@pytest.mark.parametrize("bad", [0.0, -1.0])
def test_non_positive_factor_values(bad):
    t = _table()
    t["P"] = t["P"].copy()
    t["P"][3] = bad
    with pytest.raises(FitInputError, match="factor 'P' has non-positive values"):
        _fit(t)


def test_missing_target_column():
    with pytest.raises(FitInputError, match="target column 'succes' is missing"):
        _fit(_table(), target="succes")


def test_missing_factor_column():
    with pytest.raises(FitInputError, match="factor column 'L' is missing"):
        _fit(_table(), factors=["P", "D", "L"])


@pytest.mark.parametrize("column", ["success", "P"])
def test_nan_values_are_named(column):
    t = _table()
    t[column] = t[column].copy()
    t[column][2] = np.nan
    with pytest.raises(FitInputError, match=rf"column '{column}' has 1 missing or non-finite"):
        _fit(t)


def test_non_numeric_column():
    t = _table()
    t["P"] = ["a"] * 12
    with pytest.raises(FitInputError, match="factor column 'P' is not numeric"):
        _fit(t)


def test_bad_weights_and_episodes():
    t = _table()
    t["w"] = np.zeros(12)
    with pytest.raises(FitInputError, match="weights column 'w' must be positive"):
        _fit(t, weights="w")
    t["episodes"] = np.zeros(12)
    with pytest.raises(FitInputError, match="episodes column 'episodes' must be >= 1"):
        _fit(t, episodes="episodes")
    t = _table()
    t["success"] = t["success"] * 3
    with pytest.raises(FitInputError, match="information weights need a rate in"):
        _fit(t, episodes="episodes")
    with pytest.raises(FitInputError, match="either a weights column or an episodes column"):
        _fit(_table(), weights="episodes", episodes="episodes")


def test_factor_list_problems():
    with pytest.raises(FitInputError, match="at least one factor"):
        _fit(_table(), factors=[])
    with pytest.raises(FitInputError, match="each factor may appear once"):
        _fit(_table(), factors=["P", "P"])
    with pytest.raises(FitInputError, match="also listed as a factor"):
        _fit(_table(), factors=["P", "success"])
    with pytest.raises(FitInputError, match="transform"):
        _fit(_table(), transform="log")


def test_errors_are_value_errors():
    assert issubclass(FitInputError, ValueError)


@pytest.mark.parametrize(
    "field, value",
    [("alpha_bounds", (0.0, 2.0)), ("alpha_bounds", (2.0, 1.0)), ("confidence", 1.0), ("n_starts", 0), ("bogus", 1)],
)
def test_config_rejects_bad_fields(field, value):
    with pytest.raises(ValidationError, match=field):
        ScalingFitConfig(**{field: value})


def test_a_constant_target_is_refused_not_fitted():
    # Success 0 in every run (the demo's tiny CPU runs) must not yield exponents read out of noise.
    table = {"success": [0.0] * 12, "P": [1e5, 1e6, 1e7] * 4, "D": [10, 20, 40, 80] * 3}
    with pytest.raises(FitInputError, match="target 'success' does not vary"):
        _fit(table, transform="1-x")
