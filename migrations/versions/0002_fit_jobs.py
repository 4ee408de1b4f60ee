"""Fits as jobs: a fit too large for its request is queued and run by a fit worker.

`fits` gains a status (queued, running, succeeded, failed; rows stored before are succeeded), the
queued fit's input (`pending_table`), its error, and a lease (attempts, worker_id,
lease_expires_at, started_at, finished_at). The result columns may be NULL until the fit succeeded.
Batch operations, so that SQLite (which cannot alter a column) recreates the table.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-20
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

JSON = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")
FIT_STATUSES = ("queued", "running", "succeeded", "failed")
RESULT_COLUMNS = ("parameters", "intervals", "diagnostics")


def upgrade() -> None:
    status = sa.Enum(*FIT_STATUSES, name="fit_status", native_enum=False, create_constraint=True, length=20)
    with op.batch_alter_table("fits") as batch:
        # every fit stored so far has its result: succeeded (the server defaults only fill those rows)
        batch.add_column(sa.Column("status", status, nullable=False, server_default="succeeded"))
        batch.add_column(sa.Column("pending_table", JSON, nullable=True,
                                   comment="a queued fit's input (columns, selection, sweep_ids); cleared when it ends"))
        batch.add_column(sa.Column("error", sa.Text(), nullable=True))
        batch.add_column(sa.Column("attempts", sa.Integer(), nullable=False, server_default="0"))
        batch.add_column(sa.Column("worker_id", sa.String(128), nullable=True))
        batch.add_column(sa.Column("lease_expires_at", sa.DateTime(), nullable=True))
        batch.add_column(sa.Column("started_at", sa.DateTime(), nullable=True))
        batch.add_column(sa.Column("finished_at", sa.DateTime(), nullable=True))
    with op.batch_alter_table("fits") as batch:
        batch.alter_column("status", existing_type=status, existing_nullable=False, server_default=None)
        batch.alter_column("attempts", existing_type=sa.Integer(), existing_nullable=False, server_default=None)
        for name in RESULT_COLUMNS:
            batch.alter_column(name, existing_type=JSON, nullable=True)
        batch.create_index("ix_fits_status_id", ["status", "id"])


def downgrade() -> None:
    op.execute("DELETE FROM fits WHERE status <> 'succeeded'")  # queued or failed fits have no result to keep
    with op.batch_alter_table("fits") as batch:
        batch.drop_index("ix_fits_status_id")
        batch.drop_constraint("fit_status", type_="check")  # the status enum's CHECK goes before its column
        for name in RESULT_COLUMNS:
            batch.alter_column(name, existing_type=JSON, nullable=False)
        for name in ("finished_at", "started_at", "lease_expires_at", "worker_id", "attempts", "error",
                     "pending_table", "status"):
            batch.drop_column(name)
