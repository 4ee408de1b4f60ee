"""Read-side queries of the API: listing and filtering runs, one run, sweep or job with what it shows,
progress counts, pages of jobs and artifacts."""

from __future__ import annotations

import json
import math
import re
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import sqlalchemy as sa
from sqlalchemy.dialects import postgresql
from sqlalchemy.orm import Session, aliased

from hjepa_core.configs.documents import LongInteger, parse_integer
from hjepa_core.configs.sweep import field_path_error
from service.tables import (
    Artifact,
    ExperimentSpecRecord,
    Job,
    JobOutput,
    Metric,
    Run,
    RunJob,
    Sweep,
    User,
    job_dependencies,
)
from service.jobs.states import JobStatus, RunStatus, Stage
from workers.metric_names import COMPUTE_FIELDS, compute_name, stored_name

# KEY OP NUMBER. The number is a plain decimal with few enough digits that it is always finite
# (1e999 is infinity): what the pattern admits, the filter accepts. OpenAPI states this pattern.
METRIC_NUMBER = r"[+-]?(?:[0-9]{1,15}(?:\.[0-9]{0,15})?|\.[0-9]{1,15})(?:[eE][+-]?[0-9]{1,2})?"
METRIC_FILTER_PATTERN = rf"^[A-Za-z0-9_./:-]+(?:>=|<=|==|!=|=|>|<){METRIC_NUMBER}$"
METRIC_FILTER = re.compile(rf"^(?P<key>[A-Za-z0-9_./:-]+)(?P<op>>=|<=|==|!=|=|>|<)(?P<value>{METRIC_NUMBER})$")
METRIC_FILTER_HELP = ("KEY OP NUMBER on the latest value, e.g. success_rate>=0.5: OP one of >= <= > < = == !=, "
                      "NUMBER a finite decimal (up to 15 digits each side of the point, an exponent of up to 2 "
                      "digits)")
OPERATORS = {">=": "__ge__", "<=": "__le__", "==": "__eq__", "=": "__eq__", "!=": "__ne__", ">": "__gt__",
             "<": "__lt__"}


class FilterError(ValueError):
    """A bad query filter; `loc` names the query parameter."""

    def __init__(self, param: str, message: str):
        super().__init__(f"{param}: {message}")
        self.loc = ("query", param)


@dataclass
class RunFilters:
    sweep_id: int | None = None
    sweep_ids: Sequence[int] = ()  # runs of any of these sweeps
    status: RunStatus | None = None
    owner: str | None = None
    spec: Sequence[str] = ()  # "model.preset=nano"
    metric: Sequence[str] = ()  # "success_rate>=0.5"


def _spec_filter(expression: str) -> tuple[str, bool | float | str]:
    path, sep, raw = expression.partition("=")
    if not sep or not path:
        raise FilterError("spec", f"expected PATH=VALUE, got {expression!r}")
    problem = field_path_error(path)
    if problem:
        raise FilterError("spec", f"{path}: {problem}")
    try:
        # NaN and Infinity (as JSON's parser reads them) become inf or nan, refused below like 1e999
        value = json.loads(raw, parse_constant=float, parse_int=parse_integer)
    except json.JSONDecodeError:
        value = raw  # a bare word is a string
    if isinstance(value, LongInteger):
        raise FilterError("spec", f"{path}: {value.problem()}")
    if not isinstance(value, bool | int | float | str):
        raise FilterError("spec", f"{path}: compare with a number, a boolean or a string, got {raw!r}")
    if isinstance(value, float) and not math.isfinite(value):  # no spec holds a non-finite number
        raise FilterError("spec", f"{path}: {raw!r} is not a finite number (write \"{raw}\" for the text)")
    return path, value


def _spec_condition(expression: str, dialect: str) -> sa.ColumnElement[bool]:
    path, value = _spec_filter(expression)
    if dialect == "postgresql":
        # JSONB containment (served by the GIN index): for a scalar at a path it is equality
        nested: Any = value
        for part in reversed(path.split(".")):
            nested = {part: nested}
        return sa.type_coerce(ExperimentSpecRecord.spec, postgresql.JSONB).contains(nested)
    field = ExperimentSpecRecord.spec[tuple(path.split("."))]
    if isinstance(value, bool):
        return field.as_boolean() == value
    if isinstance(value, int | float):
        return field.as_float() == float(value)
    return field.as_string() == value


def _metric_condition(expression: str) -> sa.ColumnElement[bool]:
    """Runs whose latest value (highest step) of the metric passes the threshold."""
    match = METRIC_FILTER.match(expression)
    if not match:
        raise FilterError("metric", f"expected {METRIC_FILTER_HELP}; got {expression!r}")
    threshold = float(match["value"])  # finite: the pattern's digits cannot reach infinity
    later = aliased(Metric)
    newer = sa.select(later.id).where(later.run_id == Metric.run_id, later.key == Metric.key, later.step > Metric.step)
    key = stored_name(match["key"])  # `eval/success_rate`, as MLflow shows it, is `success_rate` here
    passing = sa.select(Metric.run_id).where(Metric.key == key, ~sa.exists(newer),
                                             getattr(Metric.value, OPERATORS[match["op"]])(threshold))
    return Run.id.in_(passing)


def run_conditions(session: Session, filters: RunFilters) -> list[sa.ColumnElement[bool]]:
    conditions: list[sa.ColumnElement[bool]] = []
    if filters.sweep_id is not None:
        conditions.append(Run.sweep_id == filters.sweep_id)
    if filters.sweep_ids:
        conditions.append(Run.sweep_id.in_(list(filters.sweep_ids)))
    if filters.status is not None:
        conditions.append(Run.status == filters.status)
    if filters.owner is not None:
        conditions.append(Run.owner_id == sa.select(User.id).where(User.name == filters.owner).scalar_subquery())
    if filters.spec:  # specs are stored once per hash: find the matching few first, then their runs
        dialect = session.get_bind().dialect.name
        matching = sa.select(ExperimentSpecRecord.spec_hash).where(*(_spec_condition(e, dialect) for e in filters.spec))
        conditions.append(Run.spec_hash.in_(list(session.scalars(matching))))
    conditions += [_metric_condition(e) for e in filters.metric]
    return conditions


def list_runs(session: Session, filters: RunFilters, limit: int, offset: int,
              fields: Sequence[str] = ()) -> tuple[list[dict[str, Any]], int]:
    """A page of runs; `fields`: spec field paths whose values each run shows (FilterError for one that
    names no field)."""
    for path in fields:
        problem = field_path_error(path)
        if problem:
            raise FilterError("field", f"{path}: {problem}")
    conditions = run_conditions(session, filters)
    total = session.scalar(sa.select(sa.func.count()).select_from(Run).where(*conditions)) or 0
    rows = session.execute(sa.select(Run, User.name).join(User, User.id == Run.owner_id).where(*conditions)
                           .order_by(Run.id).limit(limit).offset(offset)).all()
    ids = [run.id for run, _ in rows]
    metrics, compute = latest_metrics(session, ids), run_compute(session, ids)
    specs: dict[str, dict[str, Any]] = {}
    if fields and rows:
        hashes = sorted({run.spec_hash for run, _ in rows})
        specs = dict(session.execute(sa.select(ExperimentSpecRecord.spec_hash, ExperimentSpecRecord.spec)
                                     .where(ExperimentSpecRecord.spec_hash.in_(hashes))).all())
    return [run_dict(run, owner, metrics.get(run.id, {}), compute.get(run.id, {}),
                     {path: spec_value(specs[run.spec_hash], path) for path in fields} if fields else None)
            for run, owner in rows], total


def runs_with_specs(session: Session, sweep_ids: Sequence[int]) -> list[tuple[Run, dict[str, Any]]]:
    """Every run of the sweeps with its stored spec, by sweep and cell."""
    query = (sa.select(Run, ExperimentSpecRecord.spec)
             .join(ExperimentSpecRecord, ExperimentSpecRecord.spec_hash == Run.spec_hash)
             .where(Run.sweep_id.in_(list(sweep_ids))).order_by(Run.sweep_id, Run.cell))
    return [(run, spec) for run, spec in session.execute(query)]


def spec_value(spec: dict[str, Any], path: str) -> Any:
    """The value at a dotted field path of a stored (filled-in) spec; None where it holds none."""
    value: Any = spec
    for part in path.split("."):
        value = value.get(part) if isinstance(value, dict) else None
    return value


def run_dict(run: Run, owner: str, metrics: dict[str, float], compute: dict[str, float] | None = None,
             fields: dict[str, Any] | None = None) -> dict[str, Any]:
    out = {"id": run.id, "sweep_id": run.sweep_id, "owner": owner, "cell": run.cell, "seed": run.seed,
           "status": run.status, "params": run.params, "spec_hash": run.spec_hash,
           "mlflow_run_id": run.mlflow_run_id, "created_at": run.created_at, "updated_at": run.updated_at,
           "metrics": metrics, "compute": compute or {}}
    return out | ({"fields": fields} if fields is not None else {})


def run_detail(session: Session, run: Run) -> dict[str, Any]:
    """`GET /runs/{id}`: the run as listed, with its spec and its stage jobs in id order."""
    owner = session.scalar(sa.select(User.name).where(User.id == run.owner_id))
    jobs = session.scalars(sa.select(Job).join(RunJob, RunJob.job_id == Job.id)
                           .where(RunJob.run_id == run.id).order_by(Job.id)).all()
    metrics = latest_metrics(session, [run.id]).get(run.id, {})
    compute = run_compute(session, [run.id]).get(run.id, {})
    spec = session.get(ExperimentSpecRecord, run.spec_hash).spec
    return {**run_dict(run, owner, metrics, compute), "spec": spec, "jobs": jobs}


def metric_values(session: Session, run_id: int, key: str | None = None) -> list[Metric]:
    """Every stored value (all steps) of the run's metrics, or of one key, by key and step."""
    query = sa.select(Metric).where(Metric.run_id == run_id)
    if key is not None:
        query = query.where(Metric.key == key)
    return list(session.scalars(query.order_by(Metric.key, Metric.step)))


def run_compute(session: Session, run_ids: Sequence[int]) -> dict[int, dict[str, float]]:
    """Each run's measured compute: its stage jobs' columns as `STAGE_wall_s`, `STAGE_cpu_s`,
    `STAGE_gpu_s` (`workers.metric_names.compute_name`), those measured only. A job that several runs
    share (one collection, one training) is shown whole in each of them."""
    if not run_ids:
        return {}
    columns = [getattr(Job, name) for name in COMPUTE_FIELDS]
    rows = session.execute(sa.select(RunJob.run_id, Job.stage, *columns).join(Job, Job.id == RunJob.job_id)
                           .where(RunJob.run_id.in_(list(run_ids))))
    out: dict[int, dict[str, float]] = defaultdict(dict)
    for run_id, stage, *values in rows:
        for name, value in zip(COMPUTE_FIELDS, values, strict=True):
            if value is not None:
                out[run_id][compute_name(stage.value, name)] = value
    return out


def latest_metrics(session: Session, run_ids: Sequence[int]) -> dict[int, dict[str, float]]:
    """Each run's metrics at their last step."""
    if not run_ids:
        return {}
    last = (sa.select(Metric.run_id, Metric.key, sa.func.max(Metric.step).label("step"))
            .where(Metric.run_id.in_(run_ids)).group_by(Metric.run_id, Metric.key).subquery())
    rows = session.execute(sa.select(Metric.run_id, Metric.key, Metric.value).join(
        last, sa.and_(Metric.run_id == last.c.run_id, Metric.key == last.c.key, Metric.step == last.c.step)))
    out: dict[int, dict[str, float]] = defaultdict(dict)
    for run_id, key, value in rows:
        out[run_id][key] = value
    return out


def run_counts(session: Session, sweep_ids: Sequence[int]) -> dict[int, dict[RunStatus, int]]:
    counts: dict[int, dict[RunStatus, int]] = {s: {} for s in sweep_ids}
    if sweep_ids:
        for sweep_id, status, n in session.execute(
                sa.select(Run.sweep_id, Run.status, sa.func.count()).where(Run.sweep_id.in_(sweep_ids))
                .group_by(Run.sweep_id, Run.status)):
            counts[sweep_id][status] = n
    return counts


def sweep_jobs(session: Session, sweep_id: int) -> dict[Stage, dict[JobStatus, list[int]]]:
    """The ids of the sweep's distinct jobs (each once, however many of its runs share it), per stage
    and status, in id order."""
    jobs = sa.select(RunJob.job_id).join(Run, Run.id == RunJob.run_id).where(Run.sweep_id == sweep_id).distinct()
    ids: dict[Stage, dict[JobStatus, list[int]]] = {}
    for stage, status, job_id in session.execute(sa.select(Job.stage, Job.status, Job.id)
                                                 .where(Job.id.in_(jobs)).order_by(Job.id)):
        ids.setdefault(stage, {}).setdefault(status, []).append(job_id)
    return ids


def job_counts(jobs: dict[Stage, dict[JobStatus, list[int]]]) -> dict[Stage, dict[JobStatus, int]]:
    """Progress per stage: how many of `sweep_jobs` are in each status."""
    return {stage: {status: len(ids) for status, ids in by_status.items()} for stage, by_status in jobs.items()}


def sweep_dict(sweep: Sweep, owner: str, runs: dict[RunStatus, int]) -> dict[str, Any]:
    return {"id": sweep.id, "name": sweep.name, "owner": owner, "priority": sweep.priority,
            "created_at": sweep.created_at, "cancelled_at": sweep.cancelled_at, "runs": runs,
            "mlflow_experiment_id": sweep.mlflow_experiment_id, "mlflow_experiment": sweep.mlflow_experiment}


def sweep_detail(session: Session, sweep: Sweep) -> dict[str, Any]:
    """`GET /sweeps/{id}`: the sweep as listed, its spec, and its jobs per stage and status."""
    owner = session.scalar(sa.select(User.name).where(User.id == sweep.owner_id))
    runs = run_counts(session, [sweep.id])[sweep.id]
    jobs = sweep_jobs(session, sweep.id)
    return {**sweep_dict(sweep, owner, runs), "spec": sweep.spec, "jobs": job_counts(jobs), "job_ids": jobs}


def list_sweeps(session: Session, owner: str | None, limit: int, offset: int) -> tuple[list[dict[str, Any]], int]:
    conditions = [User.name == owner] if owner else []
    base = sa.select(Sweep, User.name).join(User, User.id == Sweep.owner_id).where(*conditions)
    total = session.scalar(sa.select(sa.func.count()).select_from(base.subquery())) or 0
    rows = session.execute(base.order_by(Sweep.id.desc()).limit(limit).offset(offset)).all()
    counts = run_counts(session, [s.id for s, _ in rows])
    return [sweep_dict(s, name, counts[s.id]) for s, name in rows], total


def job_conditions(stage: Stage | None, status: JobStatus | None, sweep_id: int | None,
                   run_id: int | None) -> list[sa.ColumnElement[bool]]:
    conditions: list[sa.ColumnElement[bool]] = []
    if stage is not None:
        conditions.append(Job.stage == stage)
    if status is not None:
        conditions.append(Job.status == status)
    if run_id is not None:
        conditions.append(Job.id.in_(sa.select(RunJob.job_id).where(RunJob.run_id == run_id)))
    if sweep_id is not None:
        conditions.append(Job.id.in_(sa.select(RunJob.job_id).join(Run, Run.id == RunJob.run_id)
                                     .where(Run.sweep_id == sweep_id)))
    return conditions


def page(session: Session, table: type, conditions: Sequence[sa.ColumnElement[bool]], limit: int,
         offset: int) -> tuple[list[Any], int]:
    """A page of `table`'s rows that meet every condition, in id order, and how many meet them."""
    total = session.scalar(sa.select(sa.func.count()).select_from(table).where(*conditions)) or 0
    items = session.scalars(sa.select(table).where(*conditions).order_by(table.id).limit(limit).offset(offset)).all()
    return list(items), total


def artifact_conditions(job_id: int | None, run_id: int | None) -> list[sa.ColumnElement[bool]]:
    conditions: list[sa.ColumnElement[bool]] = []
    if job_id is not None:
        conditions.append(Artifact.job_id == job_id)
    if run_id is not None:
        conditions.append(Artifact.job_id.in_(sa.select(RunJob.job_id).where(RunJob.run_id == run_id)))
    return conditions


def job_detail(session: Session, job: Job) -> dict[str, Any]:
    depends_on = session.scalars(sa.select(job_dependencies.c.depends_on_id)
                                 .where(job_dependencies.c.job_id == job.id)).all()
    run_ids = session.scalars(sa.select(RunJob.run_id).where(RunJob.job_id == job.id).order_by(RunJob.run_id)).all()
    artifacts = session.scalars(sa.select(Artifact).where(Artifact.job_id == job.id).order_by(Artifact.id)).all()
    return {**{c.key: getattr(job, c.key) for c in Job.__table__.columns}, "depends_on": list(depends_on),
            "run_ids": list(run_ids), "artifacts": artifacts}


NO_OUTPUT = {
    JobStatus.upstream_failed: "no output: it never ran, since a job it needs failed",
    JobStatus.cancelled: "no output stored: it was cancelled before an attempt ended",
    JobStatus.succeeded: "no output stored: the job ended before stage output was kept",
    JobStatus.failed: "no output stored: the job ended before stage output was kept",
}


def job_outputs(session: Session, job_id: int) -> list[JobOutput]:
    return list(session.scalars(sa.select(JobOutput).where(JobOutput.job_id == job_id).order_by(JobOutput.attempt)))


def job_log_text(job: Job, outputs: Sequence[JobOutput]) -> str:
    """`hjepa logs JOB`: the job's state and status line, then each ended attempt's stdout and stderr."""
    lines = [f"job {job.id} ({job.stage}): {job.status}, attempt {job.attempts} of {job.max_attempts}"]
    if job.log_tail:
        lines.append(job.log_tail.rstrip("\n"))
    if job.error and job.error not in (job.log_tail or ""):
        lines.append(f"error: {job.error}")
    for output in outputs:
        for name in ("stdout", "stderr"):
            text = getattr(output, name)
            lines.append(f"--- attempt {output.attempt} ({output.outcome}): {name}"
                         + ("" if text else ", empty") + " ---")
            lines += [text.rstrip("\n")] if text else []
    if not outputs:
        lines.append(NO_OUTPUT.get(job.status, "no output stored yet: what the stage prints is stored when its "
                                               "attempt ends"))
    return "\n".join(lines) + "\n"
