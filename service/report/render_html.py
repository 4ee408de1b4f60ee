"""The report as one self-contained HTML page: styles inline, every image a data: URI, no script, nothing
fetched from anywhere (it opens from a file, an MLflow artifact or the API alike)."""

from __future__ import annotations

import base64
from html import escape

from service.report import layout
from service.report.contents import Explained, FitSection, Image, Report, Rollout

STYLE = """
body { font: 14px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; margin: 2rem auto; max-width: 1400px;
       padding: 0 1rem; color: #1d1d1f; }
h1 { font-size: 1.6rem; } h2 { margin-top: 2.5rem; border-bottom: 1px solid #ddd; padding-bottom: .2rem; }
table { border-collapse: collapse; margin: .6rem 0 1rem; font-size: 12.5px; }
th, td { border: 1px solid #d6d6d6; padding: .25rem .45rem; vertical-align: top; text-align: left; }
th { background: #f3f4f6; } tr.muted td { color: #8a8a8a; background: #fbfbfb; }
td.behind { font-size: 11px; color: #555; max-width: 28rem; }
.note { color: #555; font-size: 12.5px; } .figures { display: flex; flex-wrap: wrap; gap: 1rem; align-items: flex-start; }
figure { margin: 0; border: 1px solid #e2e2e2; padding: .5rem; border-radius: 4px; }
figcaption { font-size: 12px; color: #444; max-width: 40rem; }
dl.explained dt { font-weight: 600; margin-top: .6rem; } dl.explained dd { margin-left: 1rem; }
code { background: #f3f4f6; padding: 0 .2rem; border-radius: 3px; }
nav ol { columns: 2; }
"""


def data_uri(image: Image) -> str:
    return f"data:{image.mime};base64,{base64.b64encode(image.data).decode()}"


def grid(g: layout.Grid, behind_column: bool = True) -> str:
    head = "".join(f"<th>{escape(h)}</th>" for h in g.headers)
    body = []
    for i, row in enumerate(g.rows):
        muted = g.muted[i] if i < len(g.muted) else False
        cells = "".join(f'<td class="behind">{escape(c)}</td>' if behind_column and g.headers[j] == layout.BEHIND
                        else f"<td>{escape(c)}</td>" for j, c in enumerate(row))
        body.append(f'<tr class="muted">{cells}</tr>' if muted else f"<tr>{cells}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def figure(image: Image, caption: str) -> str:
    return (f'<figure><img src="{data_uri(image)}" alt="{escape(image.alt)}">'
            f"<figcaption>{escape(caption)}</figcaption></figure>")


def explained(items: tuple[Explained, ...]) -> str:
    return '<dl class="explained">' + "".join(
        f"<dt>{escape(e.headline)}</dt><dd>{escape(e.meaning)}" + (f"<br><span class=note>{escape(e.detail)}</span>"
                                                                      if e.detail else "") + "</dd>"
        for e in items) + "</dl>"


def _notes(notes: tuple[str, ...]) -> str:
    return "".join(f'<p class="note">{escape(n)}</p>' for n in notes)


def _table(table) -> str:
    lead = "" if table.ran else _notes((layout.TABLE_NOT_RUN,))
    return (f'<h3 id="table-{table.number}">{escape(layout.table_title(table))}</h3>' + lead
            + grid(layout.compared(table)) + _notes(table.notes))


def _fit(fit: FitSection) -> str:
    plots = "".join(figure(p, p.alt) for p in fit.plots)
    return (f'<h3 id="fit-{fit.fit_id}">{escape(layout.fit_title(fit))}</h3>' + grid(layout.fit_facts(fit))
            + grid(layout.parameters(fit)) + (f'<div class="figures">{plots}</div>' if plots else "")
            + _notes((fit.plot_note,) if fit.plot_note else ()) + _notes((f"{layout.fit_behind(fit)} {layout.PLOTS_NOTE}",)))


def _rollout(rollout: Rollout) -> str:
    if rollout.image is not None:
        return figure(rollout.image, layout.rollout_caption(rollout))
    return f"<figure><figcaption>{escape(layout.rollout_caption(rollout))}</figcaption></figure>"


def _heading(section: tuple[str, str]) -> str:
    return f'<h2 id="{section[0]}">{escape(section[1])}</h2>'


def render_html(report: Report) -> str:
    others, ablations = layout.split_tables(report)
    contents = "".join(f'<li><a href="#{anchor}">{escape(title)}</a></li>' for anchor, title in layout.SECTIONS)
    parts = [
        f"<h1>{escape(report.title)}</h1>", _notes((layout.made(report), *report.notes)), grid(layout.sweeps(report)),
        f"<nav><ol>{contents}</ol></nav>",
        _heading(layout.TABLES), _notes((layout.MEAN_NOTE,)), *(_table(t) for t in others),
        _heading(layout.FITS), *(_fit(f) for f in report.fits), "" if report.fits else _notes((layout.NO_FIT,)),
        _heading(layout.ABLATIONS), *(_table(t) for t in ablations),
        _heading(layout.ROLLOUTS), '<div class="figures">' + "".join(map(_rollout, report.rollouts)) + "</div>",
        _heading(layout.PROBES), grid(layout.probes(report)) if report.probes else _notes((layout.NO_PROBES,)),
        _heading(layout.UNIDENTIFIED),
        *(f"<h3>Fit {f.fit_id}</h3>" + (explained(f.unidentified + f.warnings) if f.unidentified or f.warnings
                                        else _notes((layout.ALL_IDENTIFIED,))) for f in report.fits),
        explained(report.not_fitted) if report.not_fitted else "",
        _heading(layout.RUNS), _notes((report.compute_note,)), grid(layout.runs(report)),
    ]
    return ("<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{escape(report.title)}</title><link rel=\"icon\" href=\"data:,\">"
            f"<style>{STYLE}</style></head><body>\n" + "\n".join(p for p in parts if p) + "\n</body></html>\n")
