"""Refusals answered by a later ingest: column ``refused_input.superseded_at``.

A refusal stays in ``refused_input`` as history; ``superseded_at`` is set when a later ingest
of the same folder (stored, skipped or refused again) or a later store of the same test id
answers it (``pipeline.store.ingest``). The report lists the refusals still current.
Upgrading marks the stored refusals that such a later event already answered: a later
refusal of the same path, or a test of the same id or source path ingested after it.

Revision ID: 0014
Revises: 0013
Create Date: 2026-12-19 10:00:00
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0014'
down_revision: str | Sequence[str] | None = '0013'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_ANSWERED = """
UPDATE refused_input SET superseded_at = :now
WHERE EXISTS (SELECT 1 FROM refused_input later WHERE later.path = refused_input.path
              AND later.id > refused_input.id)
   OR EXISTS (SELECT 1 FROM test t WHERE t.ingested_at > refused_input.refused_at
              AND (t.test_id = refused_input.test_id OR t.source_path = refused_input.path))
"""


def upgrade() -> None:
    with op.batch_alter_table('refused_input', schema=None, recreate='never') as batch_op:
        batch_op.add_column(sa.Column('superseded_at', sa.DateTime(timezone=True), nullable=True))
    op.get_bind().execute(sa.text(_ANSWERED), {"now": dt.datetime.now(dt.UTC)})


def downgrade() -> None:
    # SQLite 3.35+ drops a column no view reads without recreating the table
    with op.batch_alter_table('refused_input', schema=None, recreate='never') as batch_op:
        batch_op.drop_column('superseded_at')
