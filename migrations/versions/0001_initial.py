"""Initial tables: users, tokens, sweeps, experiment specs, runs, jobs (+ dependencies, run
links), artifacts, metrics, fits. Plain types only (no native enums), so it runs on PostgreSQL and SQLite alike.

Revision ID: 0001
Revises:
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

JSON = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")
STAGES = ("collect", "train", "evaluate")
JOB_STATUSES = ("blocked", "queued", "leased", "running", "succeeded", "failed", "cancelled", "upstream_failed")
RUN_STATUSES = ("queued", "running", "succeeded", "failed", "cancelled")


def enum(values: tuple[str, ...], name: str) -> sa.Enum:
    return sa.Enum(*values, name=name, native_enum=False, create_constraint=True, length=20)


def created() -> sa.Column:
    return sa.Column("created_at", sa.DateTime(), nullable=False)


def upgrade() -> None:
    op.create_table(
        "users",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("name", sa.String(128), nullable=False, unique=True),
        sa.Column("is_admin", sa.Boolean(), nullable=False),
        created(),
    )
    op.create_table(
        "api_tokens",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("user_id", sa.Integer(), sa.ForeignKey("users.id", ondelete="CASCADE"), nullable=False, index=True),
        sa.Column("token_hash", sa.String(64), nullable=False, unique=True),
        sa.Column("label", sa.String(128), nullable=False),
        created(),
        sa.Column("revoked_at", sa.DateTime(), nullable=True),
    )
    op.create_table(
        "sweeps",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("owner_id", sa.Integer(), sa.ForeignKey("users.id"), nullable=False, index=True),
        sa.Column("name", sa.String(128), nullable=False),
        sa.Column("spec", JSON, nullable=False),
        sa.Column("spec_hash", sa.String(64), nullable=False),
        sa.Column("priority", sa.Integer(), nullable=False),
        sa.Column("idempotency_key", sa.String(200), nullable=True),
        sa.Column("request_hash", sa.String(64), nullable=True),
        created(),
        sa.Column("cancelled_at", sa.DateTime(), nullable=True),
        sa.UniqueConstraint("owner_id", "idempotency_key", name="uq_sweeps_owner_idempotency_key"),
    )
    op.create_table(
        "jobs",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("key", sa.String(64), nullable=False, unique=True),
        sa.Column("stage", enum(STAGES, "job_stage"), nullable=False),
        sa.Column("payload", JSON, nullable=False),
        sa.Column("status", enum(JOB_STATUSES, "job_status"), nullable=False),
        sa.Column("priority", sa.Integer(), nullable=False),
        sa.Column("owner_id", sa.Integer(), sa.ForeignKey("users.id"), nullable=False,
                  comment="first member to submit it"),
        sa.Column("num_cpus", sa.Double(), nullable=False),
        sa.Column("num_gpus", sa.Double(), nullable=False),
        sa.Column("memory_mb", sa.Integer(), nullable=False),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("max_attempts", sa.Integer(), nullable=False),
        sa.Column("not_before", sa.DateTime(), nullable=True, comment="retry backoff: not claimable before this"),
        sa.Column("lease_expires_at", sa.DateTime(), nullable=True),
        sa.Column("heartbeat_at", sa.DateTime(), nullable=True),
        sa.Column("worker_id", sa.String(128), nullable=True),
        sa.Column("result", JSON, nullable=True),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("log_tail", sa.Text(), nullable=True),
        created(),
        sa.Column("updated_at", sa.DateTime(), nullable=False),
        sa.Column("started_at", sa.DateTime(), nullable=True),
        sa.Column("finished_at", sa.DateTime(), nullable=True),
    )
    # claim order within an owner: priority (higher first), then age
    op.create_index("ix_jobs_claim", "jobs", ["status", "owner_id", sa.text("priority DESC"), "created_at", "id"])
    op.create_index("ix_jobs_lease", "jobs", ["status", "lease_expires_at"])
    op.create_table(
        "job_dependencies",
        sa.Column("job_id", sa.Integer(), sa.ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True),
        sa.Column("depends_on_id", sa.Integer(), sa.ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True,
                  index=True),
    )
    op.create_table(
        "experiment_specs",
        sa.Column("spec_hash", sa.String(64), primary_key=True),
        sa.Column("spec", JSON, nullable=False),
        created(),
    )
    if op.get_bind().dialect.name == "postgresql":  # spec field filters use JSONB containment
        op.create_index("ix_experiment_specs_spec", "experiment_specs", ["spec"], postgresql_using="gin",
                        postgresql_ops={"spec": "jsonb_path_ops"})
    op.create_table(
        "runs",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("sweep_id", sa.Integer(), sa.ForeignKey("sweeps.id", ondelete="CASCADE"), nullable=False),
        sa.Column("owner_id", sa.Integer(), sa.ForeignKey("users.id"), nullable=False),
        sa.Column("cell", sa.Integer(), nullable=False, comment="index of this (grid cell, seed) in the sweep's expansion"),
        sa.Column("params", JSON, nullable=False, comment="the grid values of this cell, by field path"),
        sa.Column("spec_hash", sa.String(64), sa.ForeignKey("experiment_specs.spec_hash"), nullable=False, index=True),
        sa.Column("seed", sa.Integer(), nullable=False),
        sa.Column("status", enum(RUN_STATUSES, "run_status"), nullable=False),
        sa.Column("cancelled", sa.Boolean(), nullable=False),
        sa.Column("mlflow_run_id", sa.String(64), nullable=True),
        created(),
        sa.Column("updated_at", sa.DateTime(), nullable=False),
        sa.UniqueConstraint("sweep_id", "cell", name="uq_runs_sweep_cell"),
    )
    op.create_index("ix_runs_sweep_status", "runs", ["sweep_id", "status"])
    op.create_index("ix_runs_owner_status", "runs", ["owner_id", "status"])
    op.create_index("ix_runs_status_id", "runs", ["status", "id"])
    op.create_table(
        "run_jobs",
        sa.Column("run_id", sa.Integer(), sa.ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True),
        sa.Column("job_id", sa.Integer(), sa.ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True, index=True),
        sa.Column("stage", enum(STAGES, "run_job_stage"), nullable=False),
    )
    op.create_table(
        "artifacts",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("job_id", sa.Integer(), sa.ForeignKey("jobs.id", ondelete="CASCADE"), nullable=False, index=True),
        sa.Column("name", sa.String(128), nullable=False),
        sa.Column("kind", sa.String(32), nullable=False, comment="dataset | checkpoint | metrics | plot | video | ..."),
        sa.Column("uri", sa.Text(), nullable=False),
        sa.Column("checksum", sa.String(80), nullable=False, comment="e.g. sha256:<hex>"),
        sa.Column("size_bytes", sa.BigInteger(), nullable=False),
        created(),
        sa.UniqueConstraint("job_id", "name", name="uq_artifacts_job_name"),
    )
    op.create_table(
        "metrics",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("run_id", sa.Integer(), sa.ForeignKey("runs.id", ondelete="CASCADE"), nullable=False),
        sa.Column("key", sa.String(128), nullable=False),
        sa.Column("step", sa.BigInteger(), nullable=False),
        sa.Column("value", sa.Float(precision=53), nullable=False),
        created(),
        sa.UniqueConstraint("run_id", "key", "step", name="uq_metrics_run_key_step"),
    )
    op.create_index("ix_metrics_key_value", "metrics", ["key", "value"])
    op.create_table(
        "fits",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("owner_id", sa.Integer(), sa.ForeignKey("users.id"), nullable=False, index=True),
        sa.Column("sweep_id", sa.Integer(), sa.ForeignKey("sweeps.id", ondelete="SET NULL"), nullable=True, index=True),
        sa.Column("name", sa.String(128), nullable=False),
        sa.Column("spec", JSON, nullable=False, comment="the fit request: law, metric, selection"),
        sa.Column("parameters", JSON, nullable=False),
        sa.Column("intervals", JSON, nullable=False),
        sa.Column("diagnostics", JSON, nullable=False),
        sa.Column("run_ids", JSON, nullable=False),
        sa.Column("plot_uri", sa.Text(), nullable=True),
        created(),
    )


def downgrade() -> None:
    for table in ("fits", "metrics", "artifacts", "run_jobs", "runs", "experiment_specs", "job_dependencies", "jobs",
                  "sweeps", "api_tokens", "users"):
        op.drop_table(table)
