"""Compute accounting: each job keeps what its stage measured it cost.

`jobs` gains `wall_s`, `cpu_s` and `gpu_s` (double precision, NULL until a job succeeds with a
measurement; jobs finished before this revision stay NULL: nothing measured them). The training's
FLOPs need no column: they are metrics of the train stage (`flops_per_step`, `flops_total`).
Batch operations, so that SQLite (which cannot drop a column in place) recreates the table.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-27
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

COLUMNS = {  # as service.tables.COMPUTE_COMMENTS says them (a migration keeps its own copy)
    "wall_s": "seconds the stage's tasks ran (a collection: its shards' and finalize's, summed)",
    "cpu_s": "CPU-seconds of the stage's processes over those seconds",
    "gpu_s": "wall seconds on CUDA times the devices used; 0 on CPU",
}


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        for name, comment in COLUMNS.items():
            batch.add_column(sa.Column(name, sa.Float(precision=53), nullable=True, comment=comment))


def downgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        for name in reversed(COLUMNS):
            batch.drop_column(name)
