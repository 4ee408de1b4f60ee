"""What a report holds (`service.report.collect.collect_report` fills it; the renderers only lay it out).

Numbers stay numbers here; `show` is the one place that turns them into text, so the HTML page and its
Markdown twin print the same figures.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime

NOT_RUN = "not run"
NOT_IN_PAPER = "—"
NOT_RECORDED = "not recorded"


@dataclass(frozen=True)
class Stat:
    """A mean over seeds with its σ (sample standard deviation, ddof = 1; 0 for one seed)."""

    mean: float
    std: float
    n: int


@dataclass(frozen=True)
class Provenance:
    """What is behind a number: the runs, their seeds, their spec hashes and the code that ran them."""

    run_ids: tuple[int, ...]
    seeds: tuple[int, ...]
    spec_hashes: tuple[str, ...]
    code_versions: tuple[str, ...]  # NOT_RECORDED where MLflow does not have a run's

    def text(self) -> str:
        return (f"runs {_ids(self.run_ids)}; seeds {_ids(self.seeds)}; spec {_ids(tuple(h[:12] for h in self.spec_hashes))}; "
                f"code {_ids(tuple(short_version(v) for v in self.code_versions))}")


@dataclass(frozen=True)
class Image:
    """An image of the report: embedded as a data: URI in the HTML, a file beside the Markdown."""

    name: str  # file name under FILES_DIR
    mime: str  # image/png or image/gif
    data: bytes
    alt: str


@dataclass(frozen=True)
class TableRow:
    """One paper row against one of our cells (or against nothing: `ran` False, ours "not run")."""

    label: str  # the paper's
    cell: str  # which of our cells ("" when not run)
    paper: dict[str, float | str | None]
    ours: dict[str, Stat | float | int | str | None]
    provenance: Provenance | None
    ran: bool
    pending: int = 0  # runs of the cell that have not succeeded (queued, running, failed, cancelled)


@dataclass(frozen=True)
class ComparedTable:
    number: str
    title: str
    section: str
    columns: tuple[str, ...]
    paper_only: tuple[str, ...]
    ours_only: tuple[str, ...]
    percent_columns: tuple[str, ...]  # ours are rates, shown in percent
    rows: tuple[TableRow, ...]
    notes: tuple[str, ...]

    @property
    def ran(self) -> bool:
        return any(row.ran for row in self.rows)


@dataclass(frozen=True)
class Estimate:
    name: str
    value: float | None
    lo: float | None
    hi: float | None
    identified: bool
    note: str | None


@dataclass(frozen=True)
class Explained:
    """A fitter warning, or an unidentified parameter, said in words: a headline, what it means, the detail."""

    headline: str
    meaning: str
    detail: str


@dataclass(frozen=True)
class FitSection:
    fit_id: int
    name: str
    sweep_id: int | None
    created_at: datetime
    law: str  # "1 - success_rate = ε + Σ a_F F^-α_F over P, D, L"
    method: str
    confidence: float
    n_bootstrap: int
    n_points: int
    params: tuple[Estimate, ...]
    r2: float | None
    r2_unweighted: float | None
    loo_rmse: float | None
    plots: tuple[Image, ...]  # one per factor: the target against it, the curve and its band
    plot_note: str | None
    unidentified: tuple[Explained, ...]
    warnings: tuple[Explained, ...]
    provenance: Provenance
    fit_key: str
    fit_seed: int


@dataclass(frozen=True)
class Rollout:
    """A rollout GIF of one planner on one task (each frame beside the goal image), or why there is none."""

    planner: str
    task: str
    image: Image | None
    note: str
    success: float | None
    provenance: Provenance | None


@dataclass(frozen=True)
class ProbeRow:
    """The energy-landscape probe's figures (probe_*) of one model, as one planner uses it on one task."""

    model: str
    planner: str
    task: str
    figures: dict[str, float]
    source: str  # "evaluation" or "training"
    provenance: Provenance


@dataclass(frozen=True)
class RunLine:
    """One run of the report's sweeps: the facts behind every number above."""

    run_id: int
    sweep_id: int
    cell: str
    seed: int
    status: str
    success: float | None
    spec_hash: str
    code_version: str
    wall_h: float | None  # its stage jobs' wall time
    cpu_seconds: float | None  # its train + evaluate jobs' CPU-seconds (shared jobs split), as suggest costs them
    compute: dict[str, float] = field(default_factory=dict)  # compute accounting's fields, when stored


@dataclass(frozen=True)
class SweepLine:
    sweep_id: int
    name: str
    owner: str
    spec_hash: str
    runs: int
    by_status: dict[str, int]


@dataclass(frozen=True)
class Report:
    title: str
    generated_at: datetime
    code_version: str  # of the code that made the report
    sweeps: tuple[SweepLine, ...]
    tables: tuple[ComparedTable, ...]  # Tables I-V; V is the ablation table
    fits: tuple[FitSection, ...]
    not_fitted: tuple[Explained, ...]  # sweeps without a stored fit, and why that matters
    rollouts: tuple[Rollout, ...]
    probes: tuple[ProbeRow, ...]
    probe_columns: tuple[str, ...]
    runs: tuple[RunLine, ...]
    compute_columns: tuple[str, ...]
    compute_note: str
    notes: tuple[str, ...]  # about the report as a whole (e.g. MLflow could not be read)
    key: str  # content hash of everything above but the time it was made

    @property
    def images(self) -> tuple[Image, ...]:
        return tuple(image for f in self.fits for image in f.plots) + tuple(
            r.image for r in self.rollouts if r.image is not None)


# -- text ------------------------------------------------------------------------------------------


def short_version(version: str) -> str:
    """A git commit cut to 10 characters (its +dirty mark kept); anything else as it is."""
    sha, plus, rest = version.partition("+")
    if len(sha) == 40 and all(c in "0123456789abcdef" for c in sha):
        return sha[:10] + plus + rest
    return version


def _ids(values: tuple[int | str, ...], most: int = 12) -> str:
    shown = ", ".join(map(str, values[:most]))
    return shown + (f", … ({len(values)} in all)" if len(values) > most else "")


def show(value: Stat | float | int | str | None, percent: bool = False, digits: int = 3) -> str:
    """A cell's text: a Stat as mean ± σ (n), a rate in percent where asked, NOT_IN_PAPER for None."""
    if value is None:
        return NOT_IN_PAPER
    if isinstance(value, str):
        return value
    if isinstance(value, Stat):
        if percent:
            return f"{100 * value.mean:.1f} ± {100 * value.std:.1f} (n={value.n})"
        return f"{value.mean:.{digits}g} ± {value.std:.2g} (n={value.n})"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:,}"
    if percent:
        return f"{100 * value:.1f}"
    return f"{value:.{digits}g}"
