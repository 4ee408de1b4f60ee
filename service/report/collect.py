"""A report's contents from what the service stores: `collect_report(db, settings, sweep_ids) -> Report`.

Nothing is measured again: the numbers are the stored runs' metrics (their latest values, as
`service.reads` serves them), the stored fits (`service.fits`), the stage jobs' times and compute
fields, the evaluation artifacts' GIFs, and the code version each run's MLflow run records. The parts:
runs (the stored runs), compare (the paper's tables), fit_sections (the Eq. 15 fits, plots, warnings),
evaluations (rollout GIFs, energy diagnostics).
"""

from __future__ import annotations

import hashlib
import json
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import asdict, replace
from datetime import UTC, datetime
from typing import Any

import sqlalchemy as sa

from hjepa_core.configs.base import content_hash
from service.db import Database
from service.report import paper_tables as paper
from service.report.compare import cells_of, compare
from service.report.contents import NOT_RECORDED, Report, SweepLine
from service.report.evaluations import probe_rows, rollouts
from service.report.fit_sections import sweep_fits
from service.report.runs import load_runs, mlflow_code_versions, run_lines
from service.settings import Settings
from service.tables import Sweep, User


class UnknownSweep(LookupError):
    """A sweep of the report does not exist (404)."""

    def __init__(self, sweep_id: int):
        super().__init__(f"sweep {sweep_id} not found")
        self.sweep_id = sweep_id


def collect_report(db: Database, settings: Settings, sweep_ids: Sequence[int],
                   now: Callable[[], datetime] = lambda: datetime.now(UTC)) -> Report:
    """Everything the report shows about these sweeps (module doc); UnknownSweep for a missing one."""
    from workers.tracking import code_version

    sweep_ids = list(dict.fromkeys(sweep_ids))
    with db.read() as session:
        sweeps = []
        for sweep_id in sweep_ids:
            found = session.execute(sa.select(Sweep, User.name).join(User, User.id == Sweep.owner_id)
                                    .where(Sweep.id == sweep_id)).first()
            if found is None:
                raise UnknownSweep(sweep_id)
            sweeps.append(found)
        runs = load_runs(session, sweep_ids)
    experiment_ids = [sweep.mlflow_experiment_id for sweep, _ in sweeps if sweep.mlflow_experiment_id]
    versions, version_note = mlflow_code_versions(settings.mlflow_tracking_uri, experiment_ids,
                                                  {r.mlflow_run_id for r in runs if r.mlflow_run_id})
    runs = [replace(r, code_version=versions.get(r.mlflow_run_id or "", NOT_RECORDED)) for r in runs]
    facts = {r.id: r for r in runs}
    with db.read() as session:
        fit_sections, not_fitted = sweep_fits(session, sweep_ids, facts)
        lines = run_lines(session, runs)
    cells = cells_of(runs)
    tables = tuple(compare(table, cells, runs) for table in paper.PAPER_TABLES)
    probes, probe_columns = probe_rows(runs)
    compute_columns = tuple(sorted({k for line in lines for k in line.compute}))
    compute_note = (f"Compute accounting: stored for these runs: {', '.join(compute_columns)}. "
                    if compute_columns else "Compute accounting: no wall/CPU/GPU-seconds or FLOPs "
                    "fields are stored for these runs yet. ") + (
        "Wall (h): the wall time of a run's stage jobs (as measured, else from start to finish); CPU-s: what "
        "`hjepa suggest` costs a run by (its train and evaluate jobs' CPU-seconds, a job shared by several runs "
        "split among them).")
    counts: dict[int, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for r in runs:
        counts[r.sweep_id][r.status] += 1
    sweep_lines = tuple(SweepLine(s.id, s.name, owner, s.spec_hash, sum(counts[s.id].values()), dict(counts[s.id]))
                        for s, owner in sweeps)
    title = "hjepa report: " + ", ".join(f"sweep {s.id} ({s.name})" for s, _ in sweeps)
    report = Report(title=title, generated_at=now(), code_version=code_version(), sweeps=sweep_lines, tables=tables,
                    fits=tuple(fit_sections), not_fitted=tuple(not_fitted), rollouts=tuple(rollouts(runs, settings.artifact_dir)),
                    probes=tuple(probes), probe_columns=tuple(probe_columns), runs=tuple(lines),
                    compute_columns=compute_columns, compute_note=compute_note,
                    notes=(version_note,) if version_note else (), key="")
    return replace(report, key=report_key(report))


def report_key(report: Report) -> str:
    """Content hash of the report without the time it was made (images by their digest)."""
    def plain(value: Any) -> Any:
        if isinstance(value, bytes):
            return hashlib.sha256(value).hexdigest()
        if isinstance(value, dict):
            return {str(k): plain(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [plain(v) for v in value]
        if isinstance(value, datetime):
            return value.isoformat()
        return value

    document = plain(asdict(replace(report, key="", generated_at=datetime(1970, 1, 1, tzinfo=UTC))))
    return content_hash(json.loads(json.dumps(document, default=str)), length=32)
