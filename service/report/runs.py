"""The stored runs a report is made of: each with its spec, latest metrics, stage jobs, evaluation
artifact and the code version its MLflow run records (where the scheduler wrote it on creating it).

Compute accounting: a job's wall time is what its stage measured (`wall_s`), else its last
attempt's start to finish; the compute fields (`COMPUTE_FIELDS`), as job columns or run metrics, are
read wherever they are stored; CPU-seconds are those `hjepa suggest` costs a run by.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session

from hjepa_core.configs.planner import LEARNED_KINDS
from service import fits, reads, suggestions
from service.jobs.states import JobStatus, RunStatus, Stage
from service.report import paper_tables as paper
from service.report.contents import NOT_RECORDED, Provenance, RunLine
from service.tables import Artifact, ExperimentSpecRecord, Job, Run, RunJob

EVALUATION_KIND = "evaluation"  # the evaluate stage's artifact kind (workers.tasks.EVALUATION)
# Compute accounting: what a stage measured it cost, as job columns (wall_s, cpu_s, gpu_s;
# summed over a run's jobs) and as run metrics (the train stage's FLOPs). A run metric named so (or ending
# in _NAME) or a job column of that name is shown in the runs table wherever it is stored.
COMPUTE_FIELDS = ("wall_s", "cpu_s", "gpu_s", "flops_per_step", "flops_total")
MEASURED_WALL = "wall_s"  # a job's measured wall seconds, preferred to finished_at - started_at


@dataclass(frozen=True)
class JobFacts:
    id: int
    stage: str
    status: str
    started_at: datetime | None
    finished_at: datetime | None
    details: dict[str, Any]
    columns: dict[str, float]  # COMPUTE_FIELDS the job row has (compute accounting)

    @property
    def wall_seconds(self) -> float | None:
        """What the stage measured (compute accounting), else its last attempt's start to finish."""
        if self.status != JobStatus.succeeded:
            return None
        if MEASURED_WALL in self.columns:
            return self.columns[MEASURED_WALL]
        if self.started_at is None or self.finished_at is None:
            return None
        return max((self.finished_at - self.started_at).total_seconds(), 0.0)


@dataclass(frozen=True)
class RunFacts:
    """A stored run with its spec, latest metrics, jobs and MLflow code version."""

    id: int
    sweep_id: int
    seed: int
    status: str
    spec_hash: str
    spec: dict[str, Any]
    metrics: dict[str, float]
    jobs: dict[str, JobFacts]  # by stage
    evaluation_uri: str | None
    mlflow_run_id: str | None
    code_version: str = NOT_RECORDED

    @property
    def planner(self) -> str:
        return self.spec["planner"]["kind"]

    @property
    def task(self) -> str:
        return self.spec["task"]

    @property
    def learned(self) -> bool:
        return self.planner in LEARNED_KINDS

    @property
    def ablation(self) -> str:
        """paper_tables.NO_ABLATION, the one flag set, or the flags set joined by '+'."""
        return "+".join(name for name in paper.ABLATIONS if self.spec["ablations"].get(name))

    @property
    def levels(self) -> int:
        return 1 if self.spec["ablations"].get("no_level2") else int(self.spec["model"]["levels"])

    @property
    def shared(self) -> bool:
        """A model trained on a collection of both tasks (data.tasks)."""
        return len(self.spec["data"].get("tasks") or ()) > 1

    @property
    def plans_with_proposal(self) -> bool:
        return plans_with_proposal(self.spec)

    @property
    def level2(self) -> str | None:
        return level2_of(self.spec)

    @property
    def succeeded(self) -> bool:
        return self.status == RunStatus.succeeded and fits.SUCCESS_METRIC in self.metrics

    @property
    def success(self) -> float | None:
        return self.metrics.get(fits.SUCCESS_METRIC)

    @property
    def wall_seconds(self) -> float | None:
        times = [job.wall_seconds for job in self.jobs.values()]
        return sum(times) if times and None not in times else None  # type: ignore[arg-type]


def plans_with_proposal(spec: dict[str, Any]) -> bool:
    """Whether a flat or hierarchical planner plans around a fitted action proposal (otherwise plain CEM). A
    spec stored before `planner.use_proposal` existed planned around one whenever its model had one."""
    fitted = bool(spec["model"].get("action_proposal")) and spec["train"].get("proposal", {}).get("steps", 1) > 0
    return spec["planner"]["kind"] in ("flat", "hierarchical") and fitted and spec["planner"].get("use_proposal", True)


def level2_of(spec: dict[str, Any]) -> str | None:
    """A hierarchical planner's `planner.level2` (a spec stored before it existed used Eq. 7: predict)."""
    return spec["planner"].get("level2", "predict") if spec["planner"]["kind"] == "hierarchical" else None


def cell_label(spec: dict[str, Any]) -> str:
    """A cell in a few words: `hierarchical push micro L2 K4 D1 no_var_reg predict plain`, `mpc reach`."""
    kind, task = spec["planner"]["kind"], spec["task"]
    tasks = spec["data"].get("tasks") or ()
    words = [kind, task + (f" (model on {'+'.join(tasks)})" if len(tasks) > 1 and kind in LEARNED_KINDS else "")]
    if kind in LEARNED_KINDS:
        model, ablations = spec["model"], spec["ablations"]
        levels = 1 if ablations.get("no_level2") else model["levels"]
        words += [model.get("preset") or "custom", f"L{levels}"] + ([f"K{model['stride']}"] if levels > 1 else [])
        words += [f"D{spec['data']['fraction']:g}"] + [name for name in paper.ABLATIONS if ablations.get(name)]
    if kind in ("flat", "hierarchical"):
        level2 = level2_of(spec)
        words += ([level2] if level2 else []) + ["+proposal" if plans_with_proposal(spec) else "plain"]
    return " ".join(words)


def load_runs(session: Session, sweep_ids: Sequence[int]) -> list[RunFacts]:
    rows = session.execute(sa.select(Run, ExperimentSpecRecord.spec)
                           .join(ExperimentSpecRecord, ExperimentSpecRecord.spec_hash == Run.spec_hash)
                           .where(Run.sweep_id.in_(list(sweep_ids))).order_by(Run.id)).all()
    run_ids = [run.id for run, _ in rows]
    metrics = _latest_metrics(session, run_ids)
    jobs: dict[int, dict[str, JobFacts]] = defaultdict(dict)
    compute_columns = [getattr(Job, name) for name in COMPUTE_FIELDS if hasattr(Job, name)]
    for chunk in _chunks(run_ids):
        for run_id, job, *values in session.execute(
                sa.select(RunJob.run_id, Job, *compute_columns).join(Job, Job.id == RunJob.job_id)
                .where(RunJob.run_id.in_(chunk))):
            details = (job.result or {}).get("details") or {}
            columns = {c.key: float(v) for c, v in zip(compute_columns, values, strict=True) if v is not None}
            jobs[run_id][str(job.stage)] = JobFacts(job.id, str(job.stage), str(job.status), job.started_at,
                                                    job.finished_at, details, columns)
    evaluate_jobs = {facts[Stage.evaluate].id for facts in jobs.values() if Stage.evaluate in facts}
    uris = dict(session.execute(sa.select(Artifact.job_id, Artifact.uri).where(
        Artifact.job_id.in_(sorted(evaluate_jobs)), Artifact.kind == EVALUATION_KIND)).all()) if evaluate_jobs else {}
    out = []
    for run, spec in rows:
        evaluate = jobs[run.id].get(Stage.evaluate)
        out.append(RunFacts(run.id, run.sweep_id, run.seed, str(run.status), run.spec_hash, spec,
                            metrics.get(run.id, {}), dict(jobs[run.id]),
                            uris.get(evaluate.id) if evaluate else None, run.mlflow_run_id))
    return out


def _chunks(ids: Sequence[int], size: int = 5_000) -> Iterable[list[int]]:
    for start in range(0, len(ids), size):
        yield list(ids[start:start + size])


def _latest_metrics(session: Session, run_ids: Sequence[int]) -> dict[int, dict[str, float]]:
    out: dict[int, dict[str, float]] = {}
    for chunk in _chunks(run_ids):
        out.update(reads.latest_metrics(session, chunk))
    return out


def mlflow_code_versions(tracking_uri: str, experiment_ids: Sequence[str], mlflow_run_ids: set[str]) -> tuple[
        dict[str, str], str | None]:
    """{MLflow run id: its code_version tag} over the sweeps' experiments (the ids their rows record),
    and a note when MLflow could not be read (then every version reads NOT_RECORDED)."""
    if not mlflow_run_ids:
        return {}, None
    from workers.tracking import client_for, fail_fast_http
    from workers.uris import absolute_uri

    found: dict[str, str] = {}
    try:
        fail_fast_http()
        client = client_for(absolute_uri(tracking_uri))
        for experiment_id in experiment_ids:
            token = None
            while True:
                page = client.search_runs([experiment_id], max_results=1000, page_token=token)
                found |= {r.info.run_id: r.data.tags["code_version"] for r in page
                          if r.info.run_id in mlflow_run_ids and "code_version" in r.data.tags}
                token = page.token
                if not token:
                    break
    except Exception as error:  # noqa: BLE001 - MLflow down must not stop the report
        return found, f"code versions not read: MLflow unreachable ({type(error).__name__}: {str(error)[:200]})"
    return found, None


def provenance(runs: Sequence[RunFacts]) -> Provenance:
    return Provenance(tuple(r.id for r in runs), tuple(sorted({r.seed for r in runs})),
                      tuple(sorted({r.spec_hash for r in runs})), tuple(sorted({r.code_version for r in runs})))


def compute_fields(run: RunFacts) -> dict[str, float]:
    """The compute accounting fields of a run, where stored: its metrics named so (or `STAGE_NAME`) and
    the sum of its jobs' columns of that name."""
    out = {k: v for k, v in run.metrics.items() if any(k == f or k.endswith("_" + f) for f in COMPUTE_FIELDS)}
    for job in run.jobs.values():
        for name, value in job.columns.items():
            out[f"jobs_{name}"] = out.get(f"jobs_{name}", 0.0) + value
    return out


def run_lines(session: Session, runs: Sequence[RunFacts]) -> list[RunLine]:
    cpu = {}
    for chunk in _chunks([r.id for r in runs]):
        cpu |= suggestions.run_cpu_seconds(session, chunk)
    return [RunLine(r.id, r.sweep_id, cell_label(r.spec), r.seed, r.status, r.success, r.spec_hash, r.code_version,
                    None if r.wall_seconds is None else r.wall_seconds / 3600, cpu.get(r.id), compute_fields(r))
            for r in runs]
