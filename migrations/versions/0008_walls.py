"""The ore body's walls of a test: columns ``test.footwall_x0_m`` and ``test.hanging_wall_x0_m``.

The optional test.toml keys ``footwall_x0`` and ``hanging_wall_x0`` (docs/format.md): the x
of each wall line at the drawpoint's level, in m; each rises at the scheme's dip.

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-18 17:00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0008'
down_revision: str | Sequence[str] | None = '0007'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('test', schema=None, recreate='never') as batch_op:
        batch_op.add_column(sa.Column('footwall_x0_m', sa.Float(), nullable=True))
        batch_op.add_column(sa.Column('hanging_wall_x0_m', sa.Float(), nullable=True))


def downgrade() -> None:
    # SQLite 3.35+ drops a column no view reads without recreating the table
    with op.batch_alter_table('test', schema=None, recreate='never') as batch_op:
        batch_op.drop_column('hanging_wall_x0_m')
        batch_op.drop_column('footwall_x0_m')
