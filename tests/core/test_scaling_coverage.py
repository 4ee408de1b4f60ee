"""The 95 % bootstrap intervals cover the true parameters of simulated sweeps often enough.

Each dataset is a sweep simulated from known Eq. 15 parameters with binomial noise on success
(hjepa_core.scaling.synthetic), fitted with information weights. The slow test is the requirement
(>= 85 % coverage per parameter over >= 50 datasets at 1,000 resamples); the default test is a
cheap version of it.
"""

import numpy as np
import pytest

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling import fit_scaling_law
from hjepa_core.scaling.synthetic import EQ15_EXAMPLE, simulate_runs


def _coverage(n_datasets: int, n_runs: int, n_bootstrap: int) -> dict[str, float]:
    truth = EQ15_EXAMPLE.params()
    hits = dict.fromkeys(truth, 0)
    for i in range(n_datasets):
        table = simulate_runs(EQ15_EXAMPLE, n_runs, 200, np.random.default_rng(1000 + i))
        config = ScalingFitConfig(n_bootstrap=n_bootstrap, seed=i, leave_one_out=False)
        fit = fit_scaling_law(table, episodes="episodes", config=config)
        for name, est in fit.params.items():
            hits[name] += est.lo <= truth[name] <= est.hi
    return {name: count / n_datasets for name, count in hits.items()}


def test_intervals_cover_the_truth_cheap():
    coverage = _coverage(n_datasets=12, n_runs=60, n_bootstrap=200)
    assert min(coverage.values()) >= 0.75, coverage
    assert np.mean(list(coverage.values())) >= 0.85, coverage


@pytest.mark.slow
def test_intervals_cover_the_truth_in_85_percent_of_60_datasets():
    coverage = _coverage(n_datasets=60, n_runs=120, n_bootstrap=1000)
    assert min(coverage.values()) >= 0.85, coverage
