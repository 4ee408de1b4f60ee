"""The per-factor plot is a real PNG with one panel per factor."""

import io

import imageio.v3 as iio
import numpy as np
import pytest

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling import fit_scaling_law, plot_fit
from hjepa_core.scaling.plot import PANEL_SIZE, plot_factor, reference_setting
from hjepa_core.scaling.synthetic import EQ15_EXAMPLE, TrueLaw, simulate_runs


def _png_shape(png: bytes) -> tuple[int, ...]:
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    return iio.imread(io.BytesIO(png), extension=".png").shape


def test_one_panel_per_factor_with_bands():
    table = simulate_runs(EQ15_EXAMPLE, 60, 200, np.random.default_rng(0))
    fit = fit_scaling_law(table, config=ScalingFitConfig(n_bootstrap=50, leave_one_out=False))
    height, width = _png_shape(plot_fit(fit))[:2]
    assert abs(width / height - 3 * PANEL_SIZE[0] / PANEL_SIZE[1]) < 0.05
    # the reference setting is an observed value of every factor
    for value, f in zip(reference_setting(fit), fit.factors):
        assert value in table[f]


def test_plots_without_bootstrap_and_with_an_unidentified_factor():
    law = TrueLaw(levels={"P": (1, 2, 4, 8), "L": (1, 2)}, epsilon=0.1, coefficients=(0.3, 0.2), exponents=(0.5, 1.0))
    fit = fit_scaling_law(
        simulate_runs(law, 24, 500, np.random.default_rng(1)),
        factors=["P", "L"],
        config=ScalingFitConfig(n_bootstrap=0, leave_one_out=False),
    )
    height, width = _png_shape(plot_fit(fit))[:2]
    assert abs(width / height - 2 * PANEL_SIZE[0] / PANEL_SIZE[1]) < 0.05


def test_one_factor_alone_in_the_targets_units():
    table = simulate_runs(EQ15_EXAMPLE, 60, 200, np.random.default_rng(0))
    fit = fit_scaling_law(table, config=ScalingFitConfig(n_bootstrap=20, leave_one_out=False))
    for f in fit.factors:  # one panel each, in success (1 - y) rather than y
        height, width = _png_shape(plot_factor(fit, f))[:2]
        assert abs(width / height - PANEL_SIZE[0] / PANEL_SIZE[1]) < 0.05
    assert plot_factor(fit, "P", as_target=False) != plot_factor(fit, "P")
    with pytest.raises(ValueError, match="not one of"):
        plot_factor(fit, "C")
