"""SQL tables (SQLAlchemy 2.x). Created and changed only by the Alembic migrations.

A sweep expands into runs (one ExperimentSpec x one seed each); a spec is stored once in
`experiment_specs`, however many seeds and sweeps share it. A run needs jobs, one per stage; identical stage work is one job (its `key` is the content hash of what determines
it), so many runs can link the same job. Jobs depend on jobs through `job_dependencies`.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.dialects import postgresql
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from service.jobs.states import FitStatus, JobStatus, RunStatus, Stage

JSONType = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")
NAME_LENGTH = 128
HASH_LENGTH = 64
IDEMPOTENCY_KEY_LENGTH = 200
MAX_ID = 2**31 - 1  # ids are 32-bit integers in both databases
COMPUTE_COMMENTS = {  # the jobs' compute columns (migration 0003 writes the same comments)
    "wall_s": "seconds the stage's tasks ran (a collection: its shards' and finalize's, summed)",
    "cpu_s": "CPU-seconds of the stage's processes over those seconds",
    "gpu_s": "wall seconds on CUDA times the devices used; 0 on CPU",
}
OUTPUT_COMMENTS = {  # job_outputs' columns (migration 0005 writes the same comments)
    "stdout": "what the stage's tasks wrote to stdout in this attempt (its end, when longer than kept)",
    "stderr": "what they wrote to stderr (its end, when longer than kept)",
}
FIT_IDENTITY_COMMENT = ("content hash of the fit request (its name aside) and the table of runs it fits: "
                        "an identical fit asked again is this one")
SWEEP_EXPERIMENT_COMMENTS = {  # the sweeps' MLflow columns (migration 0004 writes the same comments)
    "mlflow_experiment_id": "the MLflow experiment the service made for this sweep (NULL: not made yet)",
    "mlflow_experiment": "its name: hjepa/sweep-ID, or the first free variant where that name was taken",
}


def utcnow() -> datetime:
    return datetime.now(UTC)


class UTCDateTime(sa.types.TypeDecorator):
    """Stored as naive UTC (the same on SQLite and PostgreSQL), read back timezone-aware."""

    impl = sa.DateTime
    cache_ok = True

    def process_bind_param(self, value, dialect):
        if value is not None and value.tzinfo is not None:
            value = value.astimezone(UTC).replace(tzinfo=None)
        return value

    def process_result_value(self, value, dialect):
        return None if value is None else value.replace(tzinfo=UTC)


def enum_column(enum: type, name: str) -> sa.Enum:
    return sa.Enum(enum, name=name, native_enum=False, create_constraint=True, length=20,
                   values_callable=lambda members: [m.value for m in members])


class Base(DeclarativeBase):
    type_annotation_map = {datetime: UTCDateTime(), dict[str, Any]: JSONType, list[Any]: JSONType}


class User(Base):
    __tablename__ = "users"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(sa.String(NAME_LENGTH), unique=True)
    is_admin: Mapped[bool] = mapped_column(default=False)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class ApiToken(Base):
    """A bearer token, stored only as its SHA-256 hash."""

    __tablename__ = "api_tokens"
    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(sa.ForeignKey("users.id", ondelete="CASCADE"), index=True)
    token_hash: Mapped[str] = mapped_column(sa.String(HASH_LENGTH), unique=True)
    label: Mapped[str] = mapped_column(sa.String(NAME_LENGTH), default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    revoked_at: Mapped[datetime | None]
    user: Mapped[User] = relationship(lazy="joined")


class Sweep(Base):
    __tablename__ = "sweeps"
    __table_args__ = (sa.UniqueConstraint("owner_id", "idempotency_key", name="uq_sweeps_owner_idempotency_key"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    owner_id: Mapped[int] = mapped_column(sa.ForeignKey("users.id"), index=True)
    name: Mapped[str] = mapped_column(sa.String(NAME_LENGTH))
    spec: Mapped[dict[str, Any]]
    spec_hash: Mapped[str] = mapped_column(sa.String(HASH_LENGTH))
    priority: Mapped[int] = mapped_column(default=0)
    idempotency_key: Mapped[str | None] = mapped_column(sa.String(IDEMPOTENCY_KEY_LENGTH))
    request_hash: Mapped[str | None] = mapped_column(sa.String(HASH_LENGTH))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    cancelled_at: Mapped[datetime | None]
    # recorded once the service has made the experiment (service.sweep_experiments); used by id, never by name
    mlflow_experiment_id: Mapped[str | None] = mapped_column(
        sa.String(HASH_LENGTH), comment=SWEEP_EXPERIMENT_COMMENTS["mlflow_experiment_id"])
    mlflow_experiment: Mapped[str | None] = mapped_column(
        sa.String(NAME_LENGTH), comment=SWEEP_EXPERIMENT_COMMENTS["mlflow_experiment"])


class ExperimentSpecRecord(Base):
    """An ExperimentSpec (filled in), stored once however many runs (seeds, sweeps) share it."""

    __tablename__ = "experiment_specs"
    __table_args__ = (  # spec field filters (JSONB containment) on PostgreSQL
        sa.Index("ix_experiment_specs_spec", "spec", postgresql_using="gin",
                 postgresql_ops={"spec": "jsonb_path_ops"}).ddl_if(dialect="postgresql"),
    )
    spec_hash: Mapped[str] = mapped_column(sa.String(HASH_LENGTH), primary_key=True)
    spec: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Run(Base):
    """One ExperimentSpec with one seed: one MLflow run. Its spec is `experiment.spec`."""

    __tablename__ = "runs"
    __table_args__ = (
        sa.Index("ix_runs_sweep_status", "sweep_id", "status"),
        sa.Index("ix_runs_owner_status", "owner_id", "status"),
        sa.Index("ix_runs_status_id", "status", "id"),
        sa.UniqueConstraint("sweep_id", "cell", name="uq_runs_sweep_cell"),
    )
    id: Mapped[int] = mapped_column(primary_key=True)
    sweep_id: Mapped[int] = mapped_column(sa.ForeignKey("sweeps.id", ondelete="CASCADE"))
    owner_id: Mapped[int] = mapped_column(sa.ForeignKey("users.id"))
    cell: Mapped[int] = mapped_column(comment="index of this (grid cell, seed) in the sweep's expansion")
    params: Mapped[dict[str, Any]] = mapped_column(comment="the grid values of this cell, by field path")
    spec_hash: Mapped[str] = mapped_column(sa.ForeignKey("experiment_specs.spec_hash"), index=True)
    seed: Mapped[int]
    status: Mapped[RunStatus] = mapped_column(enum_column(RunStatus, "run_status"), default=RunStatus.queued)
    cancelled: Mapped[bool] = mapped_column(default=False)
    mlflow_run_id: Mapped[str | None] = mapped_column(sa.String(HASH_LENGTH))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)
    experiment: Mapped[ExperimentSpecRecord] = relationship(lazy="raise")

    @property
    def spec(self) -> dict[str, Any]:
        return self.experiment.spec


job_dependencies = sa.Table(
    "job_dependencies",
    Base.metadata,
    sa.Column("job_id", sa.ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True),
    sa.Column("depends_on_id", sa.ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True, index=True),
)


class RunJob(Base):
    """Which jobs a run needs (many runs share a job)."""

    __tablename__ = "run_jobs"
    run_id: Mapped[int] = mapped_column(sa.ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    job_id: Mapped[int] = mapped_column(sa.ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True, index=True)
    stage: Mapped[Stage] = mapped_column(enum_column(Stage, "run_job_stage"))


class Job(Base):
    """One stage of work, identified by the content hash `key` of what determines it."""

    __tablename__ = "jobs"
    __table_args__ = (
        sa.Index("ix_jobs_claim", "status", "owner_id", sa.desc("priority"), "created_at", "id"),
        sa.Index("ix_jobs_lease", "status", "lease_expires_at"),
    )
    id: Mapped[int] = mapped_column(primary_key=True)
    key: Mapped[str] = mapped_column(sa.String(HASH_LENGTH), unique=True)
    stage: Mapped[Stage] = mapped_column(enum_column(Stage, "job_stage"))
    payload: Mapped[dict[str, Any]]
    status: Mapped[JobStatus] = mapped_column(enum_column(JobStatus, "job_status"), default=JobStatus.blocked)
    priority: Mapped[int] = mapped_column(default=0)
    owner_id: Mapped[int] = mapped_column(sa.ForeignKey("users.id"), comment="first member to submit it")
    num_cpus: Mapped[float] = mapped_column(default=1.0)
    num_gpus: Mapped[float] = mapped_column(default=0.0)
    memory_mb: Mapped[int] = mapped_column(default=0)
    attempts: Mapped[int] = mapped_column(default=0)
    max_attempts: Mapped[int] = mapped_column(default=3)
    not_before: Mapped[datetime | None] = mapped_column(comment="retry backoff: not claimable before this")
    lease_expires_at: Mapped[datetime | None]
    heartbeat_at: Mapped[datetime | None]
    worker_id: Mapped[str | None] = mapped_column(sa.String(NAME_LENGTH))
    result: Mapped[dict[str, Any] | None]
    error: Mapped[str | None] = mapped_column(sa.Text)
    log_tail: Mapped[str | None] = mapped_column(sa.Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
    # what the stage measured it cost (compute accounting, hjepa_core.compute); NULL: not measured (a job
    # unfinished, or finished before 0003). finished_at - started_at is the last attempt's elapsed time.
    wall_s: Mapped[float | None] = mapped_column(sa.Float(precision=53), comment=COMPUTE_COMMENTS["wall_s"])
    cpu_s: Mapped[float | None] = mapped_column(sa.Float(precision=53), comment=COMPUTE_COMMENTS["cpu_s"])
    gpu_s: Mapped[float | None] = mapped_column(sa.Float(precision=53), comment=COMPUTE_COMMENTS["gpu_s"])

    @property
    def resources(self) -> dict[str, float]:
        return {"num_cpus": self.num_cpus, "num_gpus": self.num_gpus, "memory_mb": self.memory_mb}


class Artifact(Base):
    """A stage output addressed by URI and content hash."""

    __tablename__ = "artifacts"
    __table_args__ = (sa.UniqueConstraint("job_id", "name", name="uq_artifacts_job_name"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    job_id: Mapped[int] = mapped_column(sa.ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(sa.String(NAME_LENGTH))
    kind: Mapped[str] = mapped_column(sa.String(32), comment="dataset | checkpoint | metrics | plot | video | ...")
    uri: Mapped[str] = mapped_column(sa.Text)
    checksum: Mapped[str] = mapped_column(sa.String(HASH_LENGTH + 16), comment="e.g. sha256:<hex>")
    size_bytes: Mapped[int] = mapped_column(sa.BigInteger)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Metric(Base):
    __tablename__ = "metrics"
    __table_args__ = (
        sa.UniqueConstraint("run_id", "key", "step", name="uq_metrics_run_key_step"),
        sa.Index("ix_metrics_key_value", "key", "value"),  # metric threshold filters
    )
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(sa.ForeignKey("runs.id", ondelete="CASCADE"))
    key: Mapped[str] = mapped_column(sa.String(NAME_LENGTH))
    step: Mapped[int] = mapped_column(sa.BigInteger, default=0)
    value: Mapped[float] = mapped_column(sa.Float(precision=53))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class JobOutput(Base):
    """What one attempt of a job's stage printed: its tasks' captured stdout and stderr (a collection's
    shard tasks and its finalize task, in order), stored with the attempt's outcome in one transaction."""

    __tablename__ = "job_outputs"
    __table_args__ = (sa.UniqueConstraint("job_id", "attempt", name="uq_job_outputs_job_attempt"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    job_id: Mapped[int] = mapped_column(sa.ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    attempt: Mapped[int]
    outcome: Mapped[str] = mapped_column(sa.String(20), comment="succeeded | failed")
    stdout: Mapped[str] = mapped_column(sa.Text, default="", comment=OUTPUT_COMMENTS["stdout"])
    stderr: Mapped[str] = mapped_column(sa.Text, default="", comment=OUTPUT_COMMENTS["stderr"])
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


fit_sweeps = sa.Table(
    "fit_sweeps",
    Base.metadata,
    sa.Column("fit_id", sa.ForeignKey("fits.id", ondelete="CASCADE"), primary_key=True),
    sa.Column("sweep_id", sa.ForeignKey("sweeps.id", ondelete="CASCADE"), primary_key=True, index=True),
    comment="the sweeps whose runs a fit fitted (a fit over a run filter may span several)",
)


class ServiceExperiment(Base):
    """An MLflow experiment the service made for itself (not a sweep's), recorded like a sweep's so that
    it is used by id, never found by name: `fits` holds every fit and report run."""

    __tablename__ = "service_experiments"
    purpose: Mapped[str] = mapped_column(sa.String(32), primary_key=True)
    mlflow_experiment_id: Mapped[str] = mapped_column(sa.String(HASH_LENGTH))
    mlflow_experiment: Mapped[str] = mapped_column(sa.String(NAME_LENGTH))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Fit(Base):
    """A scaling-law fit (Eq. 15) over stored runs. A small one is stored `succeeded`, its result
    with it; a large one is queued (fits as jobs): `parameters`, `intervals` and `diagnostics` stay
    NULL, and `pending_table` holds the runs' table, until a fit worker leases it and stores the
    result, or the error, in one transaction (`service.jobs.fit_queue`)."""

    __tablename__ = "fits"
    __table_args__ = (sa.Index("ix_fits_status_id", "status", "id"),)  # the fit workers' claim order
    id: Mapped[int] = mapped_column(primary_key=True)
    owner_id: Mapped[int] = mapped_column(sa.ForeignKey("users.id"), index=True)
    sweep_id: Mapped[int | None] = mapped_column(sa.ForeignKey("sweeps.id", ondelete="SET NULL"), index=True)
    name: Mapped[str] = mapped_column(sa.String(NAME_LENGTH), default="")
    spec: Mapped[dict[str, Any]] = mapped_column(comment="the fit request: law, metric, selection")
    status: Mapped[FitStatus] = mapped_column(enum_column(FitStatus, "fit_status"), default=FitStatus.succeeded)
    parameters: Mapped[dict[str, Any] | None]
    intervals: Mapped[dict[str, Any] | None]
    diagnostics: Mapped[dict[str, Any] | None]
    run_ids: Mapped[list[Any]]
    plot_uri: Mapped[str | None] = mapped_column(sa.Text)
    identity: Mapped[str | None] = mapped_column(sa.String(HASH_LENGTH), index=True, comment=FIT_IDENTITY_COMMENT)
    pending_table: Mapped[dict[str, Any] | None] = mapped_column(
        comment="a queued fit's input (columns, selection, sweep_ids); cleared when it ends")
    error: Mapped[str | None] = mapped_column(sa.Text)
    attempts: Mapped[int] = mapped_column(default=0)
    worker_id: Mapped[str | None] = mapped_column(sa.String(NAME_LENGTH))
    lease_expires_at: Mapped[datetime | None]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
