"""The next most informative cells of a sweep: `GET /sweeps/{id}/suggest`, `hjepa suggest`.

    found = suggest_for_sweep(db, sweep_id=3, n=3)
    first = found["suggestions"][0]
    first["cell"], first["widths_after"], first["cpu_seconds"]   # (P, D, L), expected widths, cost
    first["sweep"]                                               # a SweepSpec `hjepa submit` accepts

The science is `hjepa_core.scaling.suggest` (its docstring states the method: a preposterior
analysis on the fit's bootstrap draws). This module connects it to a stored sweep:

- the fit: the sweep's latest succeeded fit (NoFit, a 409, without one). A stored fit keeps its
  table and request but not its draws, so the draws are computed again from them: the same seed
  gives the same resamples, so the first MAX_DRAWS draws (all of them for the default 1,000) are
  the stored fit's own. Its leave-one-out refits are skipped (they do not enter the draws). The
  result is kept in memory for the last few fits asked about.
- the candidates: every valid combination, on the sweep's base spec, of the preset ladder (the
  presets of the scale the sweep uses: cpu or paper) for P, the data fractions FRACTION_LADDER and
  the sweep's own for D, and levels 1 to MAX_LEVELS for L; a factor the fit leaves out stays as the
  sweep has it. P, D and L of a candidate are counted from its spec as the fit counts them for a
  stored run (`service.fits`). One level is planned flat and more hierarchically, as the demo's
  sweeps do, unless the sweep varies the planner itself.
- the runs per cell: the sweep's seeds times the values of its other grid axes (the document keeps
  those axes, so the cell is run the way the sweep ran its cells). A cell the fit already has runs at
  gets new seeds (after the sweep's largest), since the same seeds would be the same jobs.
- the cost in CPU-seconds: measured, not modelled from first principles. A stage job's CPU-seconds
  are what its stage measured it used (`jobs.cpu_s`, compute accounting: `hjepa_core.compute`); for a job
  finished before that was stored, its wall time (finished_at - started_at of the attempt that
  succeeded) times the CPUs it reserved (num_cpus). Either is shared equally among the runs that
  use the job; a run's cost is its train and
  evaluate jobs' (a new cell of the sweep reuses the sweep's collection: the fraction is not part of
  it). `CostModel` fits c * P^b to the fitted runs' costs and a cell costs its runs times c * P^b.
  Without any measured run the cost is None and the answer says so.
- the sweep document: the sweep's own spec with the cell's preset, fraction and levels set in the
  base and their axes removed from the grid, validated as a SweepSpec.
- a factor of Eq. 15 the fit held constant (the default factors leave out one that does not vary:
  a sweep over model size and data has one value of L): the fit cannot say anything about it, so
  its candidates are cells at new values of it (the nearest first: levels 1 to MAX_LEVELS, the
  preset ladder, the fraction ladder), the fitted factors at the sweep's base. Such a cell counts
  as 1 / (the values the factor still needs) of a whole interval: with one value seen, the first
  new one gives it an effect (0.5), the second identifies its exponent (1). Their widths after are
  the fit's own (the fit's exponents do not move), their prediction unknown.
"""

from __future__ import annotations

import itertools
import threading
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

import numpy as np
import sqlalchemy as sa
from pydantic import ValidationError

from hjepa_core.configs.experiment import ExperimentSpec
from hjepa_core.configs.model import MAX_LEVELS
from hjepa_core.configs.presets import PRESETS
from hjepa_core.configs.sweep import MAX_NAME_LENGTH, SweepSpec, set_path
from hjepa_core.scaling import FitInputError, ScalingFit, fit_scaling_law
from hjepa_core.scaling.identifiability import MIN_LEVELS
from hjepa_core.scaling.suggest import CostModel, Rank, suggest_cells
from service import fits, reads
from service.db import Database
from service.jobs.states import FitStatus, JobStatus, Stage
from service.tables import ExperimentSpecRecord, Fit, Job, Run, RunJob, Sweep

MAX_DRAWS = 1_000  # bootstrap draws the suggestion uses (the stored fit's first ones)
MAX_SUGGESTIONS = 20  # n one request may ask for
FRACTION_LADDER = (1 / 64, 1 / 32, 1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0)
PRESET_PATH, FRACTION_PATH, LEVELS_PATH, PLANNER_PATH = "model.preset", "data.fraction", "model.levels", "planner.kind"
CELL_PATHS = {"P": PRESET_PATH, "D": FRACTION_PATH, "L": LEVELS_PATH}
SUGGESTED_FACTORS = frozenset(CELL_PATHS)
COSTED_STAGES = (Stage.train, Stage.evaluate)  # what a new cell of the sweep runs anew
FITS_KEPT = 8  # rebuilt fits (with their draws) kept in memory


class NoFit(Exception):
    """The sweep has no fit to suggest from, or its fit cannot serve (409); `loc` names the field."""

    def __init__(self, message: str, loc: tuple[str, ...] = ("path", "sweep_id")):
        super().__init__(message)
        self.loc = loc


# -- the fit and its draws -----------------------------------------------------------------------

_fits: OrderedDict[str, ScalingFit] = OrderedDict()
_fits_lock = threading.Lock()


def draws_config(request: fits.FitRequest):
    """The stored fit's config for its draws: no leave-one-out, at most MAX_DRAWS resamples."""
    config = request.config
    return config.model_copy(update={"leave_one_out": False, "n_bootstrap": min(config.n_bootstrap, MAX_DRAWS)})


def rebuild_fit(row: Fit) -> ScalingFit:
    """The stored fit again, with its bootstrap draws (module doc), from its table and request."""
    key = f"{row.diagnostics['key']}:{MAX_DRAWS}"
    with _fits_lock:
        if key in _fits:
            _fits.move_to_end(key)
            return _fits[key]
    request = fits.FitRequest.model_validate(row.spec)
    table = row.diagnostics["table"]
    fit = fit_scaling_law(table, request.target, request.factors, transform=request.transform,
                          episodes=fits.EPISODES_COLUMN, config=draws_config(request))
    with _fits_lock:
        _fits[key] = fit
        while len(_fits) > FITS_KEPT:
            _fits.popitem(last=False)
    return fit


# -- candidate cells -----------------------------------------------------------------------------


def _presets(spec: SweepSpec) -> list[str | None]:
    """P's candidates: the preset ladder of the scale(s) the sweep's presets belong to (in table order)."""
    used = [spec.base.model.preset, *spec.grid.get(PRESET_PATH, [])]
    scales = {PRESETS[p].scale for p in used if p in PRESETS}
    if not scales:  # explicit sizes: only the sweep's own model
        return [None]
    return [name for name, preset in PRESETS.items() if preset.scale in scales]


def _fractions(spec: SweepSpec) -> list[float]:
    used = [spec.base.data.fraction, *spec.grid.get(FRACTION_PATH, [])]
    return sorted({float(f) for f in (*FRACTION_LADDER, *used)})


def candidate_settings(spec: SweepSpec, factors: Sequence[str]) -> list[dict[str, Any]]:
    """Every combination of the candidate values of the factors the fit has (module doc), as overrides
    by field path; a factor the fit leaves out is not varied."""
    axes: dict[str, list[Any]] = {}
    if "P" in factors and _presets(spec) != [None]:
        axes[PRESET_PATH] = _presets(spec)
    if "D" in factors:
        axes[FRACTION_PATH] = _fractions(spec)
    if "L" in factors and not spec.base.ablations.no_level2:
        axes[LEVELS_PATH] = list(range(1, MAX_LEVELS + 1))
    return [dict(zip(axes, values, strict=True)) for values in itertools.product(*axes.values())]


def cell_spec(spec: SweepSpec, settings: dict[str, Any]) -> dict[str, Any]:
    """The sweep's base as written with a cell's settings (and the planner its levels call for)."""
    base = spec.base.input_dict()
    for path, value in settings.items():
        set_path(base, path, value)
    if LEVELS_PATH in settings and PLANNER_PATH not in spec.grid:
        kind = base.get("planner", {}).get("kind", spec.base.planner.kind)
        if settings[LEVELS_PATH] == 1 and kind == "hierarchical":
            set_path(base, PLANNER_PATH, "flat")
        elif settings[LEVELS_PATH] >= 2 and kind == "flat":
            set_path(base, PLANNER_PATH, "hierarchical")
    return base


def sweep_document(spec: SweepSpec, settings: dict[str, Any], seeds: list[int], rank: int) -> dict[str, Any]:
    """The sweep's own spec narrowed to one cell (module doc), validated as a SweepSpec."""
    document = spec.model_dump(mode="json")
    document["base"] = cell_spec(spec, settings)
    document["grid"] = {path: values for path, values in document["grid"].items()
                        if path not in settings and not (path == PLANNER_PATH and LEVELS_PATH in settings)}
    document["seeds"] = seeds
    document["name"] = f"{spec.name}"[: MAX_NAME_LENGTH - 12] + f"-suggested-{rank}"
    return SweepSpec.model_validate(document).model_dump(mode="json")


def _factors_of(spec_dict: dict[str, Any], factors: Sequence[str]) -> list[float]:
    """P, D, L of a cell's spec, counted as the fit counts them for a stored run."""
    full = ExperimentSpec.model_validate(spec_dict).model_dump(mode="json")
    return [fits.factor_value(name, 0, full, {}, index) for index, name in enumerate(factors)]


# -- cost ----------------------------------------------------------------------------------------


def run_cpu_seconds(session, run_ids: Sequence[int]) -> dict[int, float]:
    """Per run, the CPU-seconds of its train and evaluate jobs (module doc); runs lacking a timing of
    either are left out."""
    if not run_ids:
        return {}
    sharers = (sa.select(RunJob.job_id, sa.func.count().label("runs")).group_by(RunJob.job_id).subquery())
    rows = session.execute(
        sa.select(RunJob.run_id, Job.stage, Job.cpu_s, Job.started_at, Job.finished_at, Job.num_cpus, sharers.c.runs)
        .join(Job, Job.id == RunJob.job_id).join(sharers, sharers.c.job_id == RunJob.job_id)
        .where(RunJob.run_id.in_(list(run_ids)), Job.stage.in_(COSTED_STAGES), Job.status == JobStatus.succeeded,
               sa.or_(Job.cpu_s.is_not(None), sa.and_(Job.started_at.is_not(None), Job.finished_at.is_not(None))))
    ).all()
    seconds: dict[int, dict[str, float]] = {}
    for row in rows:
        if row.cpu_s is not None:  # measured by the stage
            cpu = row.cpu_s
        else:  # a job from before the stages measured themselves: its elapsed time x its reserved CPUs
            cpu = max((row.finished_at - row.started_at).total_seconds(), 0.0) * max(row.num_cpus, 0.0)
        seconds.setdefault(row.run_id, {})[row.stage] = cpu / max(row.runs, 1)
    return {run_id: sum(stages.values()) for run_id, stages in seconds.items() if len(stages) == len(COSTED_STAGES)}


def cost_model(session, row: Fit) -> CostModel | None:
    """c * P^b over the fitted runs with measured costs (P from the fit's table); None without P or costs."""
    table = row.diagnostics["table"]
    if "P" not in table:
        return None
    measured = run_cpu_seconds(session, table[fits.RUN_ID_COLUMN])
    pairs = [(p, measured[r]) for r, p in zip(table[fits.RUN_ID_COLUMN], table["P"], strict=True) if r in measured]
    return CostModel.fit(*zip(*pairs, strict=True)) if pairs else None


# -- the answer ----------------------------------------------------------------------------------


def suggest_for_sweep(db: Database, sweep_id: int, n: int = 3, rank: Rank = "gain") -> dict[str, Any]:
    """The n cells of sweep `sweep_id` whose runs would shrink its latest fit's exponent intervals most.
    Raises fits.UnknownSelection (404) for no such sweep and NoFit (409) when it has no usable fit."""
    with db.read() as session:
        sweep = session.get(Sweep, sweep_id)
        if sweep is None:
            raise fits.UnknownSelection(f"sweep {sweep_id} not found")
        row = session.scalar(sa.select(Fit).where(fits.of_sweep(sweep_id), Fit.status == FitStatus.succeeded)
                             .order_by(Fit.id.desc()).limit(1))
        if row is None:
            pending = session.scalar(sa.select(sa.func.count()).select_from(Fit).where(
                fits.of_sweep(sweep_id), Fit.status.in_((FitStatus.queued, FitStatus.running))))
            waiting = f" ({pending} queued or running: ask again when it has succeeded)" if pending else ""
            raise NoFit(f"sweep {sweep_id} has no fit to suggest from{waiting}; fit it first: "
                        f"POST /fits {{\"sweep_id\": {sweep_id}}} or `hjepa fit {sweep_id}`")
        spec = SweepSpec.model_validate(sweep.spec)
        costs = cost_model(session, row)
        held = held_factor_values(session, row)
        session.expunge(row)
    request = fits.FitRequest.model_validate(row.spec)
    unknown = [f for f in request.factors if f not in SUGGESTED_FACTORS]
    if unknown:
        raise NoFit(f"fit {row.id} of sweep {sweep_id} has factors {unknown}; suggestions set P, D and L "
                    "through a sweep's spec (model.preset, data.fraction, model.levels)")
    if request.config.n_bootstrap == 0:
        raise NoFit(f"fit {row.id} of sweep {sweep_id} has no bootstrap draws (n_bootstrap 0); refit it with some")
    if rank == "gain_per_cpu_second" and costs is None:
        raise NoFit(f"no stage timings are stored for the runs of fit {row.id}, so no cost to rank by; "
                    "use rank=gain", loc=("query", "rank"))
    fit = rebuild_fit(row)
    cells, settings_list = _candidates(spec, request.factors)
    fitted_cells = {tuple(x) for x in fit.data.x.tolist()}
    other_axes = int(np.prod([len(v) for path, v in spec.grid.items()
                              if path not in CELL_PATHS.values() and path != PLANNER_PATH] or [1]))
    runs = len(spec.seeds) * other_axes
    x = np.array(cells, float)
    cpu = None if costs is None else runs * costs.predict(x[:, request.factors.index("P")])
    # a fit with information weights fitted a rate over episodes; one without, any target (its residuals)
    episodes = float(spec.base.evaluation.episodes) if request.config.weighting else None
    try:
        found = suggest_cells(fit, x, runs=runs, episodes=episodes, run_episodes=row.diagnostics["table"].get(
            fits.EPISODES_COLUMN), cpu_seconds=cpu, n=n, rank=rank)
    except FitInputError as error:
        raise NoFit(f"fit {row.id} cannot give suggestions: {error}") from None
    fresh = list(range(max(spec.seeds) + 1, max(spec.seeds) + 1 + len(spec.seeds)))
    suggestions = []
    for s in found:
        settings = settings_list[s.index]
        seeds = fresh if tuple(x[s.index]) in fitted_cells else list(spec.seeds)
        suggestions.append({**s.to_dict(), "settings": settings, "seeds": seeds})
    widths = found[0].widths_now if found else {f"alpha_{f}": None for f in request.factors}
    widening = widening_suggestions(spec, held, request.factors, widths, runs, costs)
    suggestions = ranked(suggestions, widening, n, rank)
    for s in suggestions:
        s["sweep"] = sweep_document(spec, s["settings"], s.pop("seeds"), s["rank"])
    return {
        "sweep_id": sweep_id,
        "fit_id": row.id,
        "rank": rank,
        "factors": list(request.factors),
        "y": request.transform.replace("x", request.target),
        "draws": int(fit.samples.shape[0]),
        "candidates": len(cells) + len(widening),
        "widths_now": widths,
        "held": {name: sorted(values) for name, values in held.items()},
        "cost_model": None if costs is None else costs.to_dict(),
        "cost_note": None if costs is not None else
        "no stage timings are stored for the fitted runs (train and evaluate jobs with measured CPU-seconds, "
        "or a start and finish); "
        "cpu_seconds is unknown",
        "method": METHOD,
        "suggestions": suggestions,
    }


# -- factors the fit held constant ----------------------------------------------------------------


def held_factor_values(session, row: Fit) -> dict[str, set[float]]:
    """The distinct values, over the fitted runs, of each factor of Eq. 15 the fit leaves out."""
    request = fits.FitRequest.model_validate(row.spec)
    names = [name for name in CELL_PATHS if name not in (request.factors or [])]
    run_ids = list(row.diagnostics["table"][fits.RUN_ID_COLUMN])
    if not names or not run_ids:
        return {}
    specs = dict(session.execute(sa.select(Run.id, ExperimentSpecRecord.spec)
                                 .join(ExperimentSpecRecord, ExperimentSpecRecord.spec_hash == Run.spec_hash)
                                 .where(Run.id.in_(run_ids))).all())
    metrics = reads.latest_metrics(session, run_ids)
    held: dict[str, set[float]] = {}
    for name in names:
        try:
            held[name] = {fits.factor_value(name, run_id, spec, metrics.get(run_id, {})) for run_id, spec in specs.items()}
        except fits.FitRequestError:
            continue  # a run whose factor cannot be counted: no widening suggested for it
    return held


def _new_values(spec: SweepSpec, name: str) -> list[Any]:
    """The candidate settings of one factor's field, from the sweep's own outward."""
    if name == "L":
        here, values = float(spec.base.model.levels), list(range(1, MAX_LEVELS + 1))
        return sorted(values, key=lambda v: (abs(v - here), v))
    if name == "D":
        here = float(spec.base.data.fraction)
        return sorted(_fractions(spec), key=lambda v: (abs(np.log(v / here)), v))
    presets = [p for p in _presets(spec) if p is not None]
    here = presets.index(spec.base.model.preset) if spec.base.model.preset in presets else 0
    return sorted(presets, key=lambda p: (abs(presets.index(p) - here), presets.index(p)))


def widening_suggestions(spec: SweepSpec, held: dict[str, set[float]], factors: Sequence[str],
                         widths: dict[str, float | None], runs: int, costs: CostModel | None) -> list[dict[str, Any]]:
    """For each factor the fit held constant, cells at its new values in the order they are worth
    asking for (module doc), as suggestions (not yet ranked)."""
    pinned = {CELL_PATHS[f]: _base_value(spec, f) for f in factors if f in CELL_PATHS and CELL_PATHS[f] in spec.grid}
    out = []
    for name, fitted in held.items():
        seen = set(fitted)
        shown = ", ".join(f"{v:g}" for v in sorted(fitted))
        for value in _new_values(spec, name):
            settings = {**pinned, CELL_PATHS[name]: value}
            try:
                cell = dict(zip(CELL_PATHS, _factors_of(cell_spec(spec, settings), list(CELL_PATHS)), strict=True))
            except (ValidationError, ValueError, fits.FitRequestError):
                continue
            if cell[name] in seen or len(seen) >= MIN_LEVELS:
                continue
            needed = MIN_LEVELS - len(seen)
            seen.add(cell[name])
            identifies = [f"alpha_{name}"] if needed == 1 else []
            what = (f"with the cells above it gives {name} a third value, which identifies alpha_{name}" if identifies
                    else f"gives {name} a second value, so that a fit can measure its effect")
            out.append({
                "cell": cell, "runs": runs, "widths_now": dict(widths), "widths_after": dict(widths),
                "widths_after_batch": dict(widths), "identifies": identifies, "gain": 1.0 / needed,
                "cpu_seconds": None if costs is None else float(runs * costs.predict(cell["P"])),
                "predicted": {"value": None, "lo": None, "hi": None}, "noise_sd": None,
                "notes": [f"{name} is {shown} in every run the fit used, so the fit leaves it out: this cell {what}; "
                          f"fit again with --factors {','.join([*factors, name])} once its runs are in"],
                "settings": settings, "seeds": list(spec.seeds)})
    return out


def _base_value(spec: SweepSpec, name: str) -> Any:
    return {"P": spec.base.model.preset, "D": spec.base.data.fraction, "L": spec.base.model.levels}[name]


def ranked(found: list[dict[str, Any]], widening: list[dict[str, Any]], n: int, rank: Rank) -> list[dict[str, Any]]:
    """The n best of both lists, by gain (or gain per CPU-second), ranked 1..n. Each list keeps its own
    order (each was chosen greedily, a pick given those before it): the two are merged, not sorted."""
    def key(s: dict[str, Any]) -> float:
        if rank == "gain":
            return s["gain"]
        return s["gain"] / s["cpu_seconds"] if s["cpu_seconds"] else 0.0
    found, widening, best = list(found), list(widening), []
    while len(best) < n and (found or widening):
        source = widening if widening and (not found or key(widening[0]) > key(found[0])) else found
        best.append(source.pop(0))
    for position, s in enumerate(best, start=1):
        s["rank"] = position
    return best


def _candidates(spec: SweepSpec, factors: Sequence[str]) -> tuple[list[list[float]], list[dict[str, Any]]]:
    """Valid candidate cells: their factor values and settings; cells equal in (P, D, L) once."""
    seen: set[tuple[float, ...]] = set()
    cells, settings_list = [], []
    for settings in candidate_settings(spec, factors):
        data = cell_spec(spec, settings)
        try:
            values = _factors_of(data, factors)
        except (ValidationError, ValueError, fits.FitRequestError):
            continue  # a combination the spec refuses (or whose factor cannot be counted) is no candidate
        if tuple(values) in seen:
            continue
        seen.add(tuple(values))
        cells.append(values)
        settings_list.append(settings)
    if not cells:
        raise NoFit("no candidate cell of this sweep's spec is valid")
    return cells, settings_list


METHOD = ("preposterior analysis on the stored fit's bootstrap draws (hjepa_core.scaling.suggest): the law's "
          "predictions at each candidate cell under every draw, the exponents and those predictions mapped to "
          "normal scores, and a Gaussian (Kalman) update per candidate with its runs' noise (binomial at the "
          "predicted rate x the fit's over-dispersion) gives each exponent's expected interval width after the "
          "runs; cells are picked greedily, each given those above it; a cell at a third value of a factor "
          "seen at two identifies that factor's exponent and counts as a whole interval gained")
