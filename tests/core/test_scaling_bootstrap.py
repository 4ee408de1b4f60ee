"""Degenerate bootstrap resamples are skipped and counted; they never fail the fit."""

from __future__ import annotations

import numpy as np

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling import bootstrap, fit_scaling_law

# three distinct D settings for three parameters (epsilon, a_D, alpha_D): any resample that misses
# a setting cannot pin the curve
TABLE = {"y": [0.9, 0.85, 0.5, 0.55, 0.3, 0.32], "D": [10.0, 10.0, 100.0, 100.0, 1000.0, 1000.0]}


def _fit(n_bootstrap: int = 50):
    return fit_scaling_law(TABLE, "y", ["D"], transform="x",
                           config=ScalingFitConfig(n_bootstrap=n_bootstrap, seed=0, leave_one_out=False))


def test_resamples_with_too_few_settings_are_skipped_and_counted():
    fit = _fit()
    skipped = fit.convergence["bootstrap_degenerate"]
    assert 0 < skipped < 50
    assert fit.samples.shape[0] == 50 - skipped
    assert np.isfinite(fit.samples).all()
    assert any("degenerate" in w for w in fit.warnings)
    assert fit.to_dict()["convergence"]["bootstrap_degenerate"] == skipped


def test_a_singular_refit_is_dropped_not_raised(monkeypatch):
    real = bootstrap.fit_reweighted
    calls = {"n": 0}

    def singular_sometimes(problem, counts, point, config):
        calls["n"] += 1
        if counts.shape[0] > 1 or calls["n"] % 3 == 0:  # the batch, and every third single refit
            raise np.linalg.LinAlgError("Singular matrix")
        return real(problem, counts, point, config)

    monkeypatch.setattr(bootstrap, "fit_reweighted", singular_sometimes)
    fit = _fit()
    kept = fit.samples.shape[0]
    assert 0 < kept < 50
    assert fit.convergence["bootstrap_degenerate"] == 50 - kept


def test_every_resample_degenerate_gives_no_interval(monkeypatch):
    def always_singular(*_):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(bootstrap, "fit_reweighted", always_singular)
    fit = _fit(n_bootstrap=10)
    assert fit.samples is None
    assert fit.convergence["bootstrap_degenerate"] == 10
    assert fit.params["alpha_D"].lo is None


def test_no_bootstrap_counts_nothing():
    assert _fit(n_bootstrap=0).convergence["bootstrap_degenerate"] == 0
