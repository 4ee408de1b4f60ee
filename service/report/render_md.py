"""The report's Markdown twin: the same sections and tables (pipe tables), images as files in FILES_DIR
beside it (`service.report.publish` writes them)."""

from __future__ import annotations

from service.report import layout
from service.report.contents import Explained, FitSection, Image, Report

FILES_DIR = "report-files"  # beside report.md: the images it links


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def grid(g: layout.Grid) -> str:
    lines = ["| " + " | ".join(map(_cell, g.headers)) + " |", "|" + "---|" * len(g.headers)]
    lines += ["| " + " | ".join(map(_cell, row)) + " |" for row in g.rows]
    return "\n".join(lines)


def image(img: Image) -> str:
    return f"![{_cell(img.alt)}]({FILES_DIR}/{img.name})"


def explained(items: tuple[Explained, ...]) -> str:
    return "\n".join(f"- **{e.headline}.** {e.meaning}" + (f" _{e.detail}_" if e.detail else "") for e in items)


def _table(table) -> str:
    lines = [f"### {layout.table_title(table)}", ""] + ([layout.TABLE_NOT_RUN, ""] if not table.ran else [])
    return "\n".join(lines + [grid(layout.compared(table)), "", *(f"> {n}" for n in table.notes)])


def _fit(fit: FitSection) -> str:
    lines = [f"### {layout.fit_title(fit)}", "", grid(layout.fit_facts(fit)), "", grid(layout.parameters(fit)), ""]
    lines += [image(p) for p in fit.plots]
    if fit.plot_note:
        lines += ["", f"_{fit.plot_note}_"]
    return "\n".join(lines + ["", f"{layout.fit_behind(fit)} {layout.PLOTS_NOTE}"])


def _heading(section: tuple[str, str]) -> str:
    return f"## {section[1]}"


def render_markdown(report: Report) -> str:
    others, ablations = layout.split_tables(report)
    parts = [
        f"# {report.title}", layout.made(report), *report.notes, grid(layout.sweeps(report)),
        _heading(layout.TABLES), layout.MEAN_NOTE, *(_table(t) for t in others),
        _heading(layout.FITS), *(_fit(f) for f in report.fits), "" if report.fits else layout.NO_FIT,
        _heading(layout.ABLATIONS), *(_table(t) for t in ablations),
        _heading(layout.ROLLOUTS),
        *(layout.rollout_caption(r) + (f"\n\n{image(r.image)}" if r.image else "") for r in report.rollouts),
        _heading(layout.PROBES), grid(layout.probes(report)) if report.probes else layout.NO_PROBES,
        _heading(layout.UNIDENTIFIED),
        *(f"### Fit {f.fit_id}\n\n" + (explained(f.unidentified + f.warnings) if f.unidentified or f.warnings
                                       else layout.ALL_IDENTIFIED) for f in report.fits),
        explained(report.not_fitted) if report.not_fitted else "",
        _heading(layout.RUNS), report.compute_note, grid(layout.runs(report)),
    ]
    return "\n\n".join(p for p in parts if p) + "\n"
