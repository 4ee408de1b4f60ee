"""`hjepa demo`: the whole service, embedded, end to end on this machine.

Everything lives under the data dir (`--data-dir`, else HJEPA_DATA_DIR, else ./.hjepa): the SQLite
database, a local MLflow store and the artifact folder; Ray runs locally. The demo

1. migrates the database, starts a local Ray and serves the real API (uvicorn on a free port of
   127.0.0.1) with the scheduler beside it, exactly as `hjepa serve` composes them;
2. creates the member `demo` and a token (kept in DATA_DIR/demo-token, readable by its owner only,
   never printed), and submits the shipped sweeps (`examples/demo_sweep.yaml`,
   `demo_sweep_flat.yaml`, `demo_sweep_levels3.yaml`: Reach over model sizes, data fractions and one,
   two and three levels) over HTTP, each under an Idempotency-Key, so running the demo again on the
   same data dir shows the same sweeps instead of repeating them; each names the study `--study`
   (default `hjepa-demo`) unless its file names one, so MLflow groups them (tag `hjepa.study`);
3. shows progress per stage (distinct jobs succeeded of all the demo needs) until every run is done;
4. prints a results table (success per cell, mean ± σ over seeds), asks the service for the fit of
   the scaling law (Eq. 15, `POST /fits`) over the demo's runs of the first sweep's task with factors
   P (trainable parameters of the model the run trained), D (trajectories it trained on) and L
   (levels), and ends with the next steps as commands to copy: the MLflow UI on the runs (with the
   address of each sweep's runs table showing its grid columns), the CLI on the same data dir, one's
   own sweep. The table and the fit read
   P, D and L the same way (`service.fits.factor_value`: as the train stage reported them).

The demo is a list of steps (`STEPS`) run in order over one shared `DemoContext`.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hjepa_core.cli.tables import render
from hjepa_core.configs.stages import STAGES
from hjepa_core.configs.sweep import SweepSpec
from service.embedded import member_token, serve_in_thread
from service.sweep_progress import runs_live, stage_progress

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
DEMO_SWEEPS = ("demo_sweep.yaml", "demo_sweep_flat.yaml", "demo_sweep_levels3.yaml")
DEMO_MEMBER = "demo"
TOKEN_FILE = "demo-token"  # in the data dir, readable by its owner only
MLFLOW_UI_PORT = 5000  # mlflow ui's own default
DEMO_STUDY = "hjepa-demo"  # the study of the demo's sweeps, unless a sweep file names its own
FIT_FACTORS = ("P", "D", "L")
# the evaluate stage's names (hjepa_core.evaluation.metrics.summarize_episodes, .probe.energy_landscape)
EVER_SUCCESS_METRIC = "ever_success_rate"
FINAL_DISTANCE_METRIC = "final_distance_mean"
PROBE_RANK_METRIC = "probe_rank_corr"
DEFAULT_TIMEOUT_S = 3600.0
POLL_S = 1.0
EXIT_INCOMPLETE = 1


@dataclass
class DemoSweep:
    path: Path
    spec: SweepSpec
    sweep_id: int | None = None


@dataclass
class RunRow:
    """One run's outcome, as the results table and the fit read it."""

    sweep: str
    cell: int
    params: dict[str, Any]
    seed: int
    status: str
    task: str
    success: float | None
    episodes: float | None
    P: int
    D: int
    L: int
    ever_success: float | None = None
    final_distance_m: float | None = None
    probe_rank: float | None = None  # the energy-landscape probe's rank correlation (docs/science.md: the probe)


@dataclass
class DemoContext:
    """What the steps share: settings, the running service, the sweeps and their results."""

    settings: Any
    sweeps: list[DemoSweep]
    timeout: float = DEFAULT_TIMEOUT_S
    progress: bool = True
    study: str | None = DEMO_STUDY
    started: float = field(default_factory=time.monotonic)
    db: Any = None
    client: Any = None
    services: list[Callable[[], None]] = field(default_factory=list)  # stoppers, last started first
    finished: bool = False
    rows: list[RunRow] = field(default_factory=list)
    figures: dict[str, Any] = field(default_factory=dict)  # what `write_figures` keeps of this run

    @property
    def sweep_ids(self) -> list[int]:
        return [s.sweep_id for s in self.sweeps if s.sweep_id is not None]


# -- steps ---------------------------------------------------------------------------------------

def describe_sizing(ctx: DemoContext) -> None:
    """Say honestly what is being run: read from the sweep files, not written here."""
    print(f"hjepa demo: data dir {ctx.settings.data_dir.resolve()}")
    for sweep in ctx.sweeps:
        base, spec = sweep.spec.base, sweep.spec
        grid = ", ".join(f"{path} {values}" for path, values in spec.grid.items()) or "no grid"
        print(f"  {sweep.path.name}: {spec.name}, {spec.size} runs ({grid}; seeds {spec.seeds}), task {base.task}, "
              f"{base.model.levels} level(s), planner {base.planner.kind}")
    base = ctx.sweeps[0].spec.base
    observed = (f"{base.data.image_size}x{base.data.image_size} pixels" if base.data.obs_mode == "pixels"
                else f"{base.data.obs_mode} observations")
    print(f"  sizing: tiny CPU runs: {base.data.trajectories} trajectories of {base.data.episode_steps} steps of "
          f"{observed}, {base.train.steps} training steps (batch {base.train.batch_size}), "
          f"{base.evaluation.episodes} evaluation episodes per run, CPU model presets (their parameter counts P "
          f"are in the table below).")
    print("  Small enough for minutes on a CPU, large enough that success grows with P, D and L; the README's "
          "results table holds the full recipe's figures.")


def start_service(ctx: DemoContext) -> None:
    """Migrate, start Ray, serve the API with the scheduler and the fit worker beside it, and log in as
    the demo member."""
    from service.api.main import create_app
    from service.client import Client
    from service.db import Database, upgrade
    from service.jobs.fit_worker import FitWorker
    from service.jobs.scheduler import Scheduler
    from workers.ray_runtime import init_ray, shutdown_ray

    settings = ctx.settings
    # MLflow logs its store's set-up at INFO ("Creating initial MLflow database tables..."), which would
    # land between the demo's progress lines; its warnings and errors still show, and a level the user
    # set (MLFLOW_LOGGING_LEVEL) wins.
    if "MLFLOW_LOGGING_LEVEL" not in os.environ:
        logging.getLogger("mlflow").setLevel(logging.WARNING)
    upgrade(settings.database_url)
    ctx.db = Database(settings.database_url)
    ctx.services.append(ctx.db.dispose)
    init_ray(settings.ray_address, log_to_driver=False)  # in the main thread, before the server's lifespan
    ctx.services.append(shutdown_ray)
    token = member_token(ctx.db, DEMO_MEMBER, label="hjepa demo")
    app = create_app(settings, services=[Scheduler(settings=settings), FitWorker(settings=settings)], db=ctx.db)
    url, stop = serve_in_thread(app)
    ctx.services.append(stop)
    ctx.client = Client(url, token)
    token_file = write_token_file(settings.data_dir, token)
    print(f"API at {url} (member {DEMO_MEMBER!r}; while the demo runs: "
          f"HJEPA_API_URL={url} HJEPA_TOKEN=$(cat {token_file}) hjepa status SWEEP)")


def submit_sweeps(ctx: DemoContext) -> None:
    """POST every sweep file to the API, each under an Idempotency-Key derived from what is sent: the
    file as it is, or, for a file that names no study, its document with the demo's study added (the
    tag `hjepa.study` then groups the demo's sweeps in MLflow)."""
    for sweep in ctx.sweeps:
        text, fmt = study_document(sweep.path.read_text(), ctx.study)
        key = f"demo:{sweep.path.name}:{hashlib.sha256(text.encode()).hexdigest()[:16]}"
        created = ctx.client.submit_sweep(text, fmt, idempotency_key=key)
        sweep.sweep_id = created["sweep_id"]
        note = " (submitted by an earlier demo: shown again)" if created["replayed"] else (
            f", {created['jobs_created']} new jobs, {created['jobs_reused']} shared with earlier work")
        print(f"sweep {sweep.sweep_id} {sweep.spec.name}: {created['runs']} runs{note}")


def study_document(text: str, study: str | None) -> tuple[str, str]:
    """(body, format) to submit: the sweep file unchanged when it names a study (or there is none to
    add), else its document with `study` set, as JSON."""
    from hjepa_core.configs.documents import parse_document

    document = parse_document(text, "yaml")
    if not study or not isinstance(document, dict) or document.get("study"):
        return text, "yaml"
    return json.dumps({**document, "study": study}), "json"


def watch_progress(ctx: DemoContext) -> None:
    """Progress per stage until every run of the demo is final (or the timeout): one bar per stage on a
    terminal (Rich), and a plain line per change otherwise (a log file or a pipe would fill with redraws)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    deadline = ctx.started + ctx.timeout
    counts = stage_progress(ctx.db, ctx.sweep_ids)
    stages = [stage for stage in STAGES if stage in counts]
    bars = Progress(TextColumn("  {task.description:<8}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("jobs done (running {task.fields[running]}, failed {task.fields[failed]})"),
                    TimeElapsedColumn()) if ctx.progress and sys.stdout.isatty() else None
    tasks = {stage: bars.add_task(stage, total=counts[stage]["total"], running=0, failed=0)
             for stage in stages} if bars is not None else {}
    lines = ctx.progress and bars is None
    shown: dict[str, tuple[int, int, int]] = {}
    if bars is not None:
        bars.start()
    try:
        while True:
            counts = stage_progress(ctx.db, ctx.sweep_ids)
            for stage in stages:
                c = counts[stage]
                state = (c["done"], c["running"], c["failed"])
                if state == shown.get(stage):  # report changes only
                    continue
                shown[stage] = state
                if bars is not None:
                    bars.update(tasks[stage], completed=c["done"], running=c["running"], failed=c["failed"])
                elif lines:
                    print(progress_line(stage, c), flush=True)
            if runs_live(ctx.db, ctx.sweep_ids) == 0:
                ctx.finished = True
                return
            if time.monotonic() > deadline:
                print(f"\ntimeout: not every run finished within {ctx.timeout:.0f} s; results so far:")
                return
            time.sleep(POLL_S)
    finally:
        if bars is not None:
            bars.stop()


def progress_line(stage: str, counts: dict[str, int]) -> str:
    """`train     3/10 jobs done (running 2, failed 0)`: the non-terminal form of a stage's bar."""
    return (f"  {stage:<8} {counts['done']}/{counts['total']} jobs done "
            f"(running {counts['running']}, failed {counts['failed']})")


def show_results(ctx: DemoContext) -> None:
    """Success per cell, mean ± σ over seeds (σ: sample standard deviation)."""
    ctx.rows = run_rows(ctx.db, ctx.sweeps)
    print(f"\nresults ({time.monotonic() - ctx.started:.0f} s so far)")
    ctx.figures["table"] = format_results(ctx.rows)
    print(ctx.figures["table"])
    modes = sorted({(s.spec.base.data.obs_mode, s.spec.base.data.image_size) for s in ctx.sweeps})
    flags = " ".join(f"--obs-mode {mode}" + (f" --image-size {size}" if mode == "pixels" else "") for mode, size in modes)
    print(f"  P: trainable parameters at each run's own input (`hjepa models {flags}` counts the presets the same way;"
          f" plain `hjepa models` counts them at 64x64 pixels)")


def fit_task(ctx: DemoContext) -> str:
    """The task whose runs the demo's fit is over: the first sweep's (Eq. 15 fits one task)."""
    return ctx.sweeps[0].spec.base.task


def fit_scaling(ctx: DemoContext) -> None:
    """Eq. 15 over the demo's runs of the first sweep's task, fitted by the service (`POST /fits`, stored
    and logged to MLflow like any fit): y = 1 - success, factors P, D, L, weights from the episodes."""
    from service.client import ApiError, FitFailed, format_detail

    task = fit_task(ctx)
    rows = [r for r in ctx.rows if r.task == task and r.success is not None]
    print(f"\nscaling fit (Eq. 15) over {len(rows)} finished {task} runs, factors {', '.join(FIT_FACTORS)}:")
    if rows and len({r.success for r in rows}) == 1:  # the fitter would fit numerical noise
        print(f"  no fit: success is {rows[0].success:.2f} in every run, so there is nothing for Eq. 15 to explain")
        return
    request = {"name": "hjepa demo", "factors": list(FIT_FACTORS),
               "runs": {"sweep_ids": ctx.sweep_ids, "spec": [f"task={task}"]}}
    try:
        stored = ctx.client.create_fit(request)
    except ApiError as error:
        ctx.figures["fit"] = f"  no fit: {format_detail(error.detail)}"
    except FitFailed as error:
        ctx.figures["fit"] = f"  no fit: {error}"
    else:
        ctx.figures["fit"] = format_exponents(stored["fit"])
        ctx.figures["fit_id"] = stored["id"]
    print(ctx.figures["fit"])


def format_exponents(fit: dict[str, Any]) -> str:
    """The fitted exponents (and epsilon) with their bootstrap intervals, R², and the fit's warnings."""
    lines = []
    for name, estimate in fit["params"].items():
        if not (name.startswith("alpha_") or name == "epsilon"):
            continue
        if not estimate["identified"] or estimate["value"] is None:
            lines.append(f"  {name:<10} not identified: {estimate.get('note', '')}")
        else:
            interval = f"[{_number(estimate['lo'])}, {_number(estimate['hi'])}]"
            lines.append(f"  {name:<10} {estimate['value']:.3g}   {interval} ({fit['confidence']:.0%} bootstrap interval)")
    for factor, effect in fit.get("effects", {}).items():
        lines.append(f"  effect_{factor:<3} {_number(effect['value'])}   [{_number(effect['lo'])}, "
                     f"{_number(effect['hi'])}] ({effect.get('note', '')})")
    r2 = "-" if fit.get("r2") is None else f"{fit['r2']:.3f}"
    lines.append(f"  R² {r2} over {fit['n_points']} runs")
    lines += [f"  warning: {w}" for w in fit.get("warnings", [])]
    return "\n".join(lines)


def _number(value: float | None) -> str:
    return "-" if value is None else f"{value:.3g}"


def show_next_steps(ctx: DemoContext) -> None:
    """What to do next, as commands to copy: the MLflow UI, the results through the CLI, one's own sweep."""
    from workers.tracking import experiment_name
    from workers.uris import absolute_uri

    data_dir = ctx.settings.data_dir.resolve()
    experiments = ", ".join(experiment_name(s.sweep_id, s.spec.name) for s in ctx.sweeps if s.sweep_id is not None)
    first = ctx.sweep_ids[0] if ctx.sweep_ids else 1
    ui = f"http://127.0.0.1:{MLFLOW_UI_PORT}"
    print(f"\nnext steps (the demo's data dir: {data_dir})")
    print(f"  browse every run (params, curves, metrics, rollout GIFs; experiments {experiments}) in MLflow:")
    print(f"    mlflow ui --backend-store-uri {absolute_uri(ctx.settings.mlflow_tracking_uri)} --port {MLFLOW_UI_PORT}")
    views = grid_views(ctx, ui)
    if views:
        print("    then open a sweep's runs table with its grid columns, sorted by success (or pick the view "
              "\"hjepa: grid and success\" under Views):")
        for sweep_id, url in views:
            print(f"      sweep {sweep_id}: {url}")
    else:
        print(f"    then open {ui}")
    if ctx.study:
        print(f"    the demo's sweeps and fit carry the tag hjepa.study = {ctx.study}")
    print("  keep querying the results: serve the same data dir, and in another shell use the demo's token:")
    print(f"    HJEPA_DATA_DIR={data_dir} hjepa serve")
    print(f"    export HJEPA_TOKEN=$(cat {data_dir / TOKEN_FILE})")
    print(f"    hjepa sweeps ; hjepa runs --sweep {first} --columns id,model.preset,data.fraction,success_rate")
    if ctx.sweep_ids:
        sweeps = " ".join(str(i) for i in ctx.sweep_ids)
        print(f"    hjepa fit {sweeps} --spec task={fit_task(ctx)}   # Eq. 15 across the demo's sweeps, as above")
    print("  run your own sweep the same way (examples/demo_sweep.yaml is a template):")
    print("    hjepa demo --sweep MY_SWEEP.yaml")
    print(f"demo finished in {time.monotonic() - ctx.started:.0f} s")


def grid_views(ctx: DemoContext, ui: str) -> list[tuple[int, str]]:
    """(sweep id, the MLflow UI address of its experiment's grid view) for the sweeps whose experiment
    exists; [] when MLflow cannot be read (the demo's last lines do not depend on it)."""
    from workers.tracking import grid_view_url

    try:  # the experiment each sweep's record names (the service made it), never one found by name
        found = [(i, ctx.client.sweep(i).get("mlflow_experiment_id")) for i in ctx.sweep_ids]
    except Exception:  # noqa: BLE001 - a hint, not a result
        return []
    return [(i, grid_view_url(ui, experiment_id)) for i, experiment_id in found if experiment_id]


def write_figures(ctx: DemoContext) -> None:
    """Keep this run's figures in DATA_DIR/demo-figures.json: the results table and the fit as printed,
    the wall time, what the stages measured they cost, and where and when it ran. The docs quote one
    such file (`service.demo_figures`), so that every figure quoted of the demo comes from one run."""
    from service.demo_figures import FIGURES_FILE, measured_facts

    if not ctx.finished:
        return
    figures = {**measured_facts(ctx.db, ctx.sweep_ids, time.monotonic() - ctx.started),
               "sweeps": [{"file": s.path.name, "name": s.spec.name, "runs": s.spec.size} for s in ctx.sweeps],
               "command": "hjepa demo" + ("" if [s.path.name for s in ctx.sweeps] == list(DEMO_SWEEPS) else
                                         " " + " ".join(f"--sweep {s.path.name}" for s in ctx.sweeps)),
               **ctx.figures}
    path = ctx.settings.data_dir.resolve() / FIGURES_FILE
    path.write_text(json.dumps(figures, indent=1, sort_keys=True) + "\n")
    print(f"\nthis run's figures: {path}")


STEPS: list[Callable[[DemoContext], None]] = [describe_sizing, start_service, submit_sweeps, watch_progress,
                                              show_results, fit_scaling, write_figures, show_next_steps]


# -- helpers -------------------------------------------------------------------------------------

def write_token_file(data_dir: Path, token: str) -> Path:
    """Keep the demo member's token in a file only its owner can read, so that no output shows it."""
    path = data_dir.resolve() / TOKEN_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as out:
        out.write(token + "\n")
    path.chmod(0o600)  # also when the file existed with looser permissions
    return path


def run_rows(db, sweeps: list[DemoSweep]) -> list[RunRow]:
    """Every run of the demo with its evaluation's success and the scaling factors of its model, read
    from the run's stored metrics as the fits read them (`service.fits.factor_value`)."""
    from service import fits, reads

    names = {s.sweep_id: s.spec.name for s in sweeps}
    with db.read() as session:
        runs = reads.runs_with_specs(session, list(names))
        metrics_of = reads.latest_metrics(session, [run.id for run, _ in runs])
    rows = []
    for run, spec in runs:
        metrics = metrics_of.get(run.id, {})
        P, D, L = (int(fits.factor_value(name, run.id, spec, metrics)) for name in FIT_FACTORS)
        rows.append(RunRow(
            sweep=names[run.sweep_id], cell=run.cell, params=run.params, seed=run.seed, status=str(run.status),
            task=spec["task"], success=metrics.get(fits.SUCCESS_METRIC), episodes=metrics.get(fits.EPISODES_METRIC),
            P=P, D=D, L=L, ever_success=metrics.get(EVER_SUCCESS_METRIC),
            final_distance_m=metrics.get(FINAL_DISTANCE_METRIC), probe_rank=metrics.get(PROBE_RANK_METRIC)))
    return rows


def mean_and_sigma(values: list[float]) -> str:
    from hjepa_core.evaluation.metrics import sample_std

    if not values:
        return "-"
    sigma = sample_std(values) if len(values) > 1 else float("nan")
    return f"{sum(values) / len(values):.2f} ± {sigma:.2f}"


def mean_of(group: list[RunRow], field_name: str, scale: float = 1.0, digits: int = 2) -> str:
    values = [getattr(r, field_name) for r in group if getattr(r, field_name) is not None]
    return f"{scale * sum(values) / len(values):.{digits}f}" if values else "-"


def format_results(rows: list[RunRow]) -> str:
    """One line per (sweep, cell): its grid values, P, D, L, success mean ± σ over its seeds, and the
    means of ever-success, final distance and the energy probe's rank correlation (what says whether
    a model that fails came close, and whether its energy could rank plans at all)."""
    cells: dict[tuple[str, str], list[RunRow]] = defaultdict(list)
    for row in rows:  # the seeds of a grid cell share its grid values
        cells[(row.sweep, json.dumps(row.params, sort_keys=True))].append(row)
    table = []
    for (sweep, _), group in cells.items():
        first = group[0]
        label = " ".join(f"{path.rsplit('.', 1)[-1]}={value}" for path, value in first.params.items()) or "default"
        done = [r.success for r in group if r.success is not None]
        unfinished = sorted({r.status for r in group if r.success is None})
        table.append([sweep, label, f"{first.P:,}", first.D, first.L, mean_and_sigma(done),
                      f"{len(done)}/{len(group)} seeds", mean_of(group, "ever_success"),
                      mean_of(group, "final_distance_m", 100.0, 1), mean_of(group, "probe_rank"),
                      f"({', '.join(unfinished)})" if unfinished else ""])
    headers = ["sweep", "cell", "P", "D", "L", "success (mean ± σ)", "seeds", "ever", "final cm", "probe", ""]
    text = render(headers, table, right=["P", "D", "L", "ever", "final cm", "probe"], indent=2)
    return (f"{text}\n  ever: success at any step; final cm: final distance to the goal; probe: the energy probe's "
            "rank correlation (docs/science.md: Can this model plan?)")


# -- the command ---------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-dir", type=Path, default=None, help="the demo's data dir (default: HJEPA_DATA_DIR "
                                                                   "or ./.hjepa)")
    parser.add_argument("--sweep", type=Path, action="append", dest="sweeps",
                        help="a sweep file to run instead of the shipped ones (repeatable)")
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, help="give up after this many seconds")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--study", default=DEMO_STUDY,
                        help=f"the study name that groups the demo's sweeps in MLflow (tag hjepa.study; default "
                             f"{DEMO_STUDY}); a sweep file that names its own study keeps it")


def run(args: argparse.Namespace) -> int:
    from service.settings import Settings

    settings = Settings(**({"data_dir": args.data_dir} if args.data_dir else {}))
    files = args.sweeps or [EXAMPLES / name for name in DEMO_SWEEPS]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        print(f"hjepa demo: sweep files not found: {', '.join(missing)}", file=sys.stderr)
        return 2
    ctx = DemoContext(settings=settings, sweeps=[DemoSweep(f, SweepSpec.from_file(f)) for f in files],
                      timeout=args.timeout, progress=not args.quiet, study=args.study or None)
    try:
        for step in STEPS:
            step(ctx)
    finally:
        for stop in reversed(ctx.services):
            stop()
    return 0 if ctx.finished else EXIT_INCOMPLETE
