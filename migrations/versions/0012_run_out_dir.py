"""Where a run wrote its files: column ``pipeline_run.out_dir``.

The run's output folder (``--out``, absolute): its grids are under ``OUT/grids``, so
``drawlab export --out ELSEWHERE`` can still find them. NULL for runs before this revision.

Revision ID: 0012
Revises: 0011
Create Date: 2026-12-18 20:00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0012'
down_revision: str | Sequence[str] | None = '0011'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('pipeline_run', schema=None, recreate='never') as batch_op:
        batch_op.add_column(sa.Column('out_dir', sa.Text(), nullable=True))


def downgrade() -> None:
    # SQLite 3.35+ drops a column no view reads without recreating the table
    with op.batch_alter_table('pipeline_run', schema=None, recreate='never') as batch_op:
        batch_op.drop_column('out_dir')
