"""The next most informative cell (`hjepa_core.scaling.suggest`) on synthetic sweeps where the answer is known.

Two designs from a known Eq. 15 law:
- L observed at only two values: alpha_L is not identified, and a run at the third value is what
  identifies it;
- D observed only over a narrow band (400 to 600 trajectories): alpha_D is barely determined, and runs
  far below the band pin it (a brute-force refit of every candidate, done once while building this,
  put the smallest D first).
The suggestion must rank those cells first, and adding the suggested cell's simulated runs and
refitting must shrink the exponents' intervals more than adding a random candidate's does.
"""

from __future__ import annotations

import numpy as np
import pytest

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling import FitInputError, fit_scaling_law, power_law_sum
from hjepa_core.scaling.suggest import (
    CostModel,
    candidate_grid,
    normal_scores,
    observation_variance,
    suggest_cells,
)
from hjepa_core.scaling.synthetic import TrueLaw, simulate_runs

CONFIG = ScalingFitConfig(n_bootstrap=200, leave_one_out=False)
EPISODES = 500
RUNS_PER_CELL = 4
NARROW_D = TrueLaw(levels={"P": (1e5, 3e5, 1e6, 3e6), "D": (400, 500, 600), "L": (1, 2, 3)},
                   epsilon=0.05, coefficients=(5.0, 2.0, 0.2), exponents=(0.3, 0.4, 1.0))
TWO_L = TrueLaw(levels={"P": (1e5, 3e5, 1e6, 3e6), "D": (50, 200, 800), "L": (1, 2)},
                epsilon=0.05, coefficients=(5.0, 2.0, 0.2), exponents=(0.3, 0.4, 1.0))
CANDIDATES = {"P": (1e5, 1e6, 3e6), "D": (50, 100, 200, 400, 600, 1200), "L": (1, 2, 3)}
SEEDS = (0, 1, 2)
RANDOM_CELLS = 4  # random next cells per seed


def fit_law(law: TrueLaw, seed: int, runs: int = 72):
    table = simulate_runs(law, runs, EPISODES, np.random.default_rng(seed))
    return table, fit_scaling_law(table, episodes="episodes", config=CONFIG)


def suggest(table, fit, n: int = 3, **kwargs):
    cells = candidate_grid(CANDIDATES, fit.factors)
    return cells, suggest_cells(fit, cells, runs=RUNS_PER_CELL, episodes=EPISODES, run_episodes=table["episodes"],
                                n=n, **kwargs)


def with_runs_at(law: TrueLaw, table, cell: np.ndarray, rng: np.random.Generator) -> dict:
    """The table plus RUNS_PER_CELL simulated runs at `cell` (the law's rate, binomial episodes)."""
    failure = power_law_sum(np.tile(cell, (RUNS_PER_CELL, 1)), law.epsilon, np.array(law.coefficients),
                            np.array(law.exponents))
    out = {f: np.concatenate([table[f], np.full(RUNS_PER_CELL, cell[i])]) for i, f in enumerate(law.factors)}
    out["success"] = np.concatenate([table["success"], rng.binomial(EPISODES, 1.0 - failure) / EPISODES])
    out["episodes"] = np.concatenate([table["episodes"], np.full(RUNS_PER_CELL, float(EPISODES))])
    return out


def widths_of(fit) -> dict[str, float]:
    """Each exponent's interval width; an unidentified exponent spans the whole search box."""
    lo, hi = fit.config.alpha_bounds
    return {f: fit.params[f"alpha_{f}"].hi - fit.params[f"alpha_{f}"].lo if fit.params[f"alpha_{f}"].identified
            else hi - lo for f in fit.factors}


def relative_widths(fit, before: dict[str, float]) -> float:
    """Sum over exponents of width after / width before."""
    return sum(width / before[f] for f, width in widths_of(fit).items())


@pytest.fixture(scope="module")
def narrow_fits():
    return {seed: fit_law(NARROW_D, seed) for seed in SEEDS}


def test_a_third_value_of_a_factor_seen_at_two_comes_first_and_identifies_its_exponent():
    table, fit = fit_law(TWO_L, 0)
    assert not fit.params["alpha_L"].identified
    _, suggestions = suggest(table, fit)
    first = suggestions[0]
    assert first.x["L"] == 3 and first.identifies == ["alpha_L"]
    assert first.widths_now["alpha_L"] is None and first.widths_after["alpha_L"] is None
    assert any("identifies alpha_L" in note for note in first.notes)
    # once the batch holds L = 3, no later cell is credited with identifying alpha_L again
    assert all(s.identifies == [] for s in suggestions[1:])


@pytest.mark.parametrize("seed", SEEDS)
def test_the_far_end_of_a_narrow_axis_comes_first(narrow_fits, seed):
    table, fit = narrow_fits[seed]
    _, suggestions = suggest(table, fit)
    first = suggestions[0]
    assert first.x["D"] == min(CANDIDATES["D"])
    assert first.widths_after["alpha_D"] < 0.8 * first.widths_now["alpha_D"]  # alpha_D is what it pins
    assert first.gain > 0 and any("extrapolation: D=50" in note for note in first.notes)
    assert all(first.widths_after[name] <= first.widths_now[name] + 1e-12 for name in first.widths_now)


def test_the_suggestion_beats_a_random_next_cell(narrow_fits):
    """The suggestion earns its place: refit with the suggested cell's runs, and with a random
    candidate's, on three data seeds and four random cells each (fixed seeds, common noise)."""
    suggested, random_cells = [], []
    pick = np.random.default_rng(17)
    for seed in SEEDS:
        table, fit = narrow_fits[seed]
        cells, suggestions = suggest(table, fit, n=1)
        before = widths_of(fit)

        def refit(cell):
            grown = with_runs_at(NARROW_D, table, cell, np.random.default_rng(1000 + seed))
            return relative_widths(fit_scaling_law(grown, episodes="episodes", config=CONFIG), before)

        suggested.append(refit(cells[suggestions[0].index]))
        random_cells += [refit(cells[c]) for c in pick.choice(len(cells), RANDOM_CELLS, replace=False)]
    assert np.mean(suggested) < np.mean(random_cells) - 0.1, (suggested, random_cells)
    assert np.mean(suggested) < np.median(random_cells)
    assert np.mean(suggested) < len(NARROW_D.factors) - 0.2  # the intervals did shrink


def test_suggestions_are_distinct_cells_and_the_batch_only_narrows(narrow_fits):
    table, fit = narrow_fits[0]
    cells, suggestions = suggest(table, fit, n=4)
    assert [s.rank for s in suggestions] == [1, 2, 3, 4]
    assert len({s.index for s in suggestions}) == 4
    for earlier, later in zip(suggestions, suggestions[1:]):
        for name, width in later.widths_after_batch.items():
            assert width <= earlier.widths_after_batch[name] + 1e-12
    first = suggestions[0]
    assert first.widths_after == first.widths_after_batch  # the first is alone in its batch
    assert first.runs == RUNS_PER_CELL and first.cpu_seconds is None
    assert set(first.to_dict()) >= {"cell", "widths_now", "widths_after", "gain", "cpu_seconds", "predicted"}


def test_ranking_per_cpu_second_trades_gain_for_cost(narrow_fits):
    table, fit = narrow_fits[0]
    cells = candidate_grid(CANDIDATES, fit.factors)
    cost = np.where(cells[:, 1] == min(CANDIDATES["D"]), 1e6, 10.0)  # the informative cells are dear
    common = dict(runs=RUNS_PER_CELL, episodes=EPISODES, run_episodes=table["episodes"], n=1)
    by_gain = suggest_cells(fit, cells, cpu_seconds=cost, **common)[0]
    per_cost = suggest_cells(fit, cells, cpu_seconds=cost, rank="gain_per_cpu_second", **common)[0]
    assert by_gain.x["D"] == 50 and by_gain.cpu_seconds == 1e6
    assert per_cost.x["D"] != 50 and per_cost.cpu_seconds == 10.0
    with pytest.raises(FitInputError, match="needs a positive cost"):
        suggest_cells(fit, cells, rank="gain_per_cpu_second", **common)


def test_noise_is_binomial_at_the_predicted_rate_times_the_over_dispersion(narrow_fits):
    table, fit = narrow_fits[0]
    cell = np.array([[1e6, 500.0, 2.0]])
    plain = observation_variance(fit, cell, EPISODES)[0]
    rate = 1.0 - power_law_sum(cell, *_split_point(fit))[0]
    assert plain == pytest.approx(rate * (1 - rate) / EPISODES, rel=0.1)  # averaged over the draws
    assert observation_variance(fit, cell, 50)[0] == pytest.approx(10 * plain)
    dispersed = observation_variance(fit, cell, EPISODES, table["episodes"])[0]
    assert plain <= dispersed < 3 * plain  # the data are binomial: little over-dispersion
    residual = observation_variance(fit, cell, None)[0]  # no episodes: the residual variance
    assert residual == pytest.approx(np.sum(fit.data.weights * fit.residuals**2) / (fit.data.n_points - 7))


def _split_point(fit):
    k = len(fit.factors)
    return fit.point[0], fit.point[1 : 1 + k], fit.point[1 + k :]


def test_bad_input_is_refused(narrow_fits):
    table, fit = narrow_fits[0]
    no_draws = fit_scaling_law(table, episodes="episodes", config=CONFIG.model_copy(update={"n_bootstrap": 0}))
    cells = candidate_grid(CANDIDATES, fit.factors)
    with pytest.raises(FitInputError, match="bootstrap draws"):
        suggest_cells(no_draws, cells)
    with pytest.raises(FitInputError, match="one column per factor"):
        suggest_cells(fit, cells[:, :2])
    with pytest.raises(FitInputError, match="lack factor"):
        candidate_grid({"P": [1.0]}, ("P", "D"))
    with pytest.raises(FitInputError, match="n must be"):
        suggest_cells(fit, cells, n=0)


def test_normal_scores_are_rank_based():
    z = np.array([[1.0, 5.0], [100.0, 5.0], [3.0, 5.0]])
    scores = normal_scores(z)
    assert np.argsort(scores[:, 0]).tolist() == [0, 2, 1]
    assert np.allclose(scores[:, 1], 0.0)  # all tied: no spread, so no information


def test_cost_model_fits_a_power_of_p():
    p = np.array([1e5, 1e5, 4e5, 2e6])
    model = CostModel.fit(p, 3.0 * p**0.5)
    assert model.exponent == pytest.approx(0.5) and model.predict(1e6) == pytest.approx(3.0 * 1e3)
    one_size = CostModel.fit([1e5, 1e5], [10.0, 12.0])
    assert one_size.exponent == 1.0 and one_size.predict(2e5) == pytest.approx(2 * np.sqrt(120.0))
    assert CostModel.fit([1e5], [0.0]) is None
