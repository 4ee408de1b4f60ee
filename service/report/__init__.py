"""`hjepa report` and `GET /sweeps/{id}/report`: the paper's study as one page.

    made = make_report(db, settings, [3, 4], owner="alice")
    made.files["report.html"]        # self-contained HTML (images as data: URIs)
    made.files["report.md"]          # its Markdown twin; images under report-files/
    made.mlflow                      # the "report" run in each sweep's MLflow experiment

Modules: collect (what the service stores -> a typed `Report`; nothing measured again), contents (the
`Report` and its parts), paper_tables (the paper's Tables I-V and which runs each row is compared
with), layout (the tables as rows of text, shared by both renderers), render_html, render_md,
publish (files, zip, MLflow).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from service.db import Database
from service.report.collect import UnknownSweep, collect_report
from service.report.contents import Report
from service.report.publish import log_to_mlflow, report_files
from service.settings import Settings
from service.sweep_experiments import sweep_experiments

__all__ = ["MadeReport", "UnknownSweep", "make_report"]


@dataclass(frozen=True)
class MadeReport:
    report: Report
    files: dict[str, bytes]  # report.html, report.md, report-files/...
    mlflow: dict[str, Any]  # what log_to_mlflow did ({"logged": False, ...} when skipped or unreachable)


def make_report(db: Database, settings: Settings, sweep_ids: Sequence[int], owner: str,
                log: bool = True) -> MadeReport:
    """Collect, render, and (with `log`) log the report to its sweeps' MLflow experiments."""
    report = collect_report(db, settings, sweep_ids)
    files = report_files(report)
    mlflow = log_to_mlflow(sweep_experiments(db, settings), report, files, owner) if log else {
        "logged": False, "skipped": True}
    return MadeReport(report, files, mlflow)
