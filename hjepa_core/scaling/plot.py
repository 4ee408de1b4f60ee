"""The fit as a picture: one panel per factor, data points and the fitted curve with its interval band.

Other factors vary between runs, so raw points would mix their effects. Each panel therefore shows
the curve with the other factors held at a reference setting (the observed value nearest their
geometric mean), and each point adjusted to that setting by the fitted law:
y_i - sum_{j != F} a_j (x_ij^-alpha_j - ref_j^-alpha_j). The band is the bootstrap percentile
interval of the curve at the reference setting.
"""

from __future__ import annotations

import io

import numpy as np

from hjepa_core.scaling.bootstrap import percentile_interval
from hjepa_core.scaling.diagnostics import evaluate_params
from hjepa_core.scaling.identifiability import levels
from hjepa_core.scaling.law import transform_target
from hjepa_core.scaling.result import ScalingFit

CURVE_POINTS = 200
LOG_AXIS_RATIO = 10.0  # a factor spanning at least this ratio is drawn on a log axis
PANEL_SIZE = (4.2, 3.4)  # inches
DPI = 110


def reference_setting(fit: ScalingFit) -> np.ndarray:
    """Per factor, the observed value nearest (in log) to the geometric mean of its runs."""
    ref = []
    for i, values in enumerate(levels(fit.data).values()):
        geo = np.exp(np.log(fit.data.x[:, i]).mean())
        ref.append(values[np.argmin(np.abs(np.log(values) - np.log(geo)))])
    return np.array(ref)


def plot_fit(fit: ScalingFit) -> bytes:
    """PNG bytes of the per-factor panels (matplotlib Agg; no global pyplot state is touched)."""
    k = len(fit.factors)
    fig, axes = _figure(PANEL_SIZE[0] * k, k)
    ref = reference_setting(fit)
    for i, ax in enumerate(axes):
        _draw_panel(ax, fit, i, ref, as_target=False)
    return _png(fig)


def plot_factor(fit: ScalingFit, factor: str, as_target: bool = True) -> bytes:
    """PNG bytes of one factor's panel alone (the same panel as in `plot_fit`). With `as_target`, in the
    target's own units: a fit of 1 - success is drawn as success (points, curve and band mapped back)."""
    if factor not in fit.factors:
        raise ValueError(f"factor {factor!r} is not one of the fit's {list(fit.factors)}")
    fig, (ax,) = _figure(PANEL_SIZE[0], 1)
    _draw_panel(ax, fit, fit.factors.index(factor), reference_setting(fit), as_target)
    return _png(fig)


def _figure(width: float, panels: int):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, PANEL_SIZE[1]), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(1, panels, squeeze=False)[0]


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    return buffer.getvalue()


def _draw_panel(ax, fit: ScalingFit, i: int, ref: np.ndarray, as_target: bool) -> None:
    """Factor i's panel: the runs adjusted to the reference setting, the curve, its band (module doc)."""
    factors, x, y = fit.factors, fit.data.x, fit.data.y
    k = len(factors)
    f = factors[i]
    # shown on y's scale, or mapped back to the target's (both transforms are their own inverse)
    shown = (lambda v: transform_target(v, fit.data.transform)) if as_target else (lambda v: v)
    at_ref = np.broadcast_to(ref, x.shape)
    # move every point to the reference setting of the other factors (module doc)
    others_here = evaluate_params(x, fit.point) - evaluate_params(np.where(np.arange(k) == i, x, at_ref), fit.point)
    adjusted = y - others_here
    grid = _curve_grid(x[:, i])
    curve_x = np.repeat(ref[None], grid.size, axis=0)
    curve_x[:, i] = grid
    identified = fit.params[f"alpha_{f}"].identified
    if fit.samples is not None:
        lo, hi = percentile_interval(evaluate_params(curve_x, fit.samples), fit.config.confidence)
        ax.fill_between(grid, shown(lo), shown(hi), alpha=0.25, color="C0", label=f"{fit.config.confidence:.0%} band")
    ax.plot(grid, shown(evaluate_params(curve_x, fit.point)), "C0" if identified else "C0--", label="fit")
    ax.scatter(x[:, i], shown(adjusted), s=12, color="C1", alpha=0.7, label="runs (adjusted)", zorder=3)
    if x[:, i].max() / x[:, i].min() >= LOG_AXIS_RATIO:
        ax.set_xscale("log")
    ax.set_xlabel(f)
    ax.set_ylabel(fit.data.target if as_target else _target_label(fit))
    ax.set_title(_title(fit, f), fontsize=9)
    others = ", ".join(f"{g}={ref[j]:.3g}" for j, g in enumerate(factors) if j != i)
    if others:
        ax.text(0.02, 0.02, f"at {others}", transform=ax.transAxes, fontsize=7, color="0.35")
    ax.legend(fontsize=7, loc="lower right" if as_target and fit.data.transform == "1-x" else "upper right")


def _curve_grid(values: np.ndarray) -> np.ndarray:
    return np.exp(np.linspace(np.log(values.min()), np.log(values.max()), CURVE_POINTS))


def _target_label(fit: ScalingFit) -> str:
    return f"1 - {fit.data.target}" if fit.data.transform == "1-x" else fit.data.target


def _title(fit: ScalingFit, f: str) -> str:
    alpha = fit.params[f"alpha_{f}"]
    if not alpha.identified:
        return f"alpha_{f}: unidentified"
    if alpha.lo is None:
        return f"alpha_{f} = {alpha.value:.3g}"
    return f"alpha_{f} = {alpha.value:.3g} [{alpha.lo:.3g}, {alpha.hi:.3g}]"
