"""The report's tables as rows of text, shared by the HTML page and its Markdown twin (so both print the
same cells); each renderer only draws them."""

from __future__ import annotations

from dataclasses import dataclass

from service.report.contents import (
    NOT_IN_PAPER,
    NOT_RUN,
    ComparedTable,
    FitSection,
    Report,
    Rollout,
    short_version,
    show,
)

BEHIND = "Behind it"

# the sections, in order: (anchor, heading)
TABLES, FITS, ABLATIONS, ROLLOUTS, PROBES, UNIDENTIFIED, RUNS = (
    ("tables", "The paper's tables, ours beside them"),
    ("fits", "The scaling law (Eq. 15)"),
    ("ablations", "Ablations (Table V), with the collapse detector's verdict per run"),
    ("rollouts", "Rollouts: a GIF per planner and task, the goal image beside each frame"),
    ("probes", "Energy diagnostics per model (the probe_* figures)"),
    ("unidentified", "What is unidentified, and why"),
    ("runs", "Runs behind the numbers"),
)
SECTIONS = (TABLES, FITS, ABLATIONS, ROLLOUTS, PROBES, UNIDENTIFIED, RUNS)
ABLATION_TABLE = "V"  # shown in its own section
MEAN_NOTE = ('Ours: mean ± σ over a cell\'s seeds (σ: sample standard deviation), n runs. A paper row no run matches '
             'reads "not run".')
TABLE_NOT_RUN = 'No run of these sweeps matches this table: the paper\'s figures, ours "not run".'
NO_FIT = "No sweep of this report has a stored fit (see below)."
NO_PROBES = "No probe_* figures are stored for these runs (evaluation.probe.states 0, or no learned planner)."
ALL_IDENTIFIED = "Every parameter is identified; the fitter warned of nothing."
PLOTS_NOTE = ("Each plot: the target against one factor, the other factors held at a reference setting (runs "
              "adjusted to it by the law), the fitted curve and its bootstrap band.")


def made(report: Report) -> str:
    return (f"Made {report.generated_at:%Y-%m-%d %H:%M} UTC by code {short_version(report.code_version)}; report key "
            f"{report.key}. Every figure is read from what the service stores; none is measured again.")


def split_tables(report: Report) -> tuple[list[ComparedTable], list[ComparedTable]]:
    """(the paper's tables but the ablations, the ablation table)."""
    return ([t for t in report.tables if t.number != ABLATION_TABLE],
            [t for t in report.tables if t.number == ABLATION_TABLE])


def table_title(table: ComparedTable) -> str:
    return f"Table {table.number}: {table.title} (paper {table.section})"


def fit_title(fit: FitSection) -> str:
    return f"Fit {fit.fit_id}" + (f" ({fit.name})" if fit.name else "") + (
        f" of sweep {fit.sweep_id}" if fit.sweep_id is not None else "")


def fit_behind(fit: FitSection) -> str:
    return f"Behind it: {fit.provenance.text()}; fit key {fit.fit_key}, bootstrap seed {fit.fit_seed}."


def rollout_caption(rollout: Rollout) -> str:
    return f"{rollout.planner} on {rollout.task}: {rollout.note}." + (
        f" Behind it: {rollout.provenance.text()}." if rollout.provenance else "")


@dataclass(frozen=True)
class Grid:
    headers: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    muted: tuple[bool, ...] = ()  # rows to draw faded (a paper row no run matches)


def compared(table: ComparedTable) -> Grid:
    """Paper row | our cell | per compared column: paper, ours | paper-only | ours-only | behind it."""
    headers = ["Paper's row", "Our cell"]
    for column in table.columns:
        headers += [f"{column}: paper", f"{column}: ours"]
    headers += [f"{c} (paper)" for c in table.paper_only] + [f"{c} (ours)" for c in table.ours_only] + [BEHIND]
    rows, muted = [], []
    for row in table.rows:
        cells = [row.label, row.cell or NOT_RUN]
        for column in table.columns:
            cells += [show(row.paper.get(column)), show(row.ours.get(column), percent=column in table.percent_columns)]
        cells += [show(row.paper.get(c)) for c in table.paper_only] + [show(row.ours.get(c)) for c in table.ours_only]
        behind = row.provenance.text() if row.provenance else ""
        if row.pending:
            behind += f"; {row.pending} run(s) not finished"
        rows.append(tuple(cells + [behind]))
        muted.append(not row.ran)
    return Grid(tuple(headers), tuple(rows), tuple(muted))


def parameters(fit: FitSection) -> Grid:
    rows = []
    for e in fit.params:
        if not e.identified:
            rows.append((e.name, "not identified", NOT_IN_PAPER, e.note or ""))
            continue
        interval = NOT_IN_PAPER if e.lo is None else f"[{show(e.lo)}, {show(e.hi)}]"
        rows.append((e.name, show(e.value), interval, e.note or ""))
    return Grid(("Parameter", "Value", f"{fit.confidence:.0%} interval", "Note"), tuple(rows))


def fit_facts(fit: FitSection) -> Grid:
    return Grid(("Law", "Method", "Runs", "Bootstrap", "R²", "R² (unweighted)", "LOO RMSE"), ((
        fit.law, fit.method, str(fit.n_points), str(fit.n_bootstrap), show(fit.r2), show(fit.r2_unweighted),
        show(fit.loo_rmse)),))


def probes(report: Report) -> Grid:
    headers = ("Model", "Planner", "Task", "From", *report.probe_columns, BEHIND)
    rows = tuple((p.model, p.planner, p.task, p.source, *(show(p.figures.get(c)) for c in report.probe_columns),
                  p.provenance.text()) for p in report.probes)
    return Grid(headers, rows)


def sweeps(report: Report) -> Grid:
    rows = tuple((str(s.sweep_id), s.name, s.owner, s.spec_hash[:12], str(s.runs),
                  ", ".join(f"{n} {status}" for status, n in sorted(s.by_status.items())))
                 for s in report.sweeps)
    return Grid(("Sweep", "Name", "Owner", "Spec hash", "Runs", "By status"), rows)


def runs(report: Report) -> Grid:
    headers = ("Run", "Sweep", "Cell", "Seed", "Status", "Success", "Spec hash", "Code version", "Wall (h)",
               "CPU-s", *report.compute_columns)
    rows = tuple((str(r.run_id), str(r.sweep_id), r.cell, str(r.seed), r.status,
                  NOT_IN_PAPER if r.success is None else f"{100 * r.success:.1f} %", r.spec_hash[:12],
                  short_version(r.code_version), show(r.wall_h), show(r.cpu_seconds),
                  *(show(r.compute.get(c)) for c in report.compute_columns)) for r in report.runs)
    return Grid(headers, rows)
