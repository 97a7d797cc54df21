"""Forecast warnings and stale schemes.

- ``forecast_result.warnings``: the geometry's plausibility warnings (ore out of the drawn
  quantities' reach, an area implausible against the scheme's model, a stop at the first
  point); the view ``forecast_summary`` at V2 shows them (docs/forecast.md);
- table ``analysed_test``: the tests (and their contents) a scheme's stored results were
  made from; the views ``scheme_fit`` and ``scheme_fit_all`` at V4 call a fit stale when
  its scheme's tests differ from these (a test added, replaced or gone). Existing results
  are taken to be made from the tests that have a fit of their own (every analysed test
  has its per-repetition fits); a test without one makes its scheme stale.

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-19 10:00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from models.analysis_views import FIT_VIEWS_V3, FIT_VIEWS_V4
from models.forecast import SUMMARY_VIEWS_V1, SUMMARY_VIEWS_V2
from models.views import drop_view_sql

revision: str = '0011'
down_revision: str | Sequence[str] | None = '0010'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

BACKFILL = """
INSERT INTO analysed_test (scheme_id, test_id, content_sha256)
SELECT t.scheme_id, t.test_id, t.content_sha256 FROM test t
WHERE EXISTS (SELECT 1 FROM fit_result fr WHERE fr.test_pk = t.id)
"""


def _drop(views) -> None:  # SQLite: a batch rebuild of a table a view reads fails
    for name, _ in reversed(views):
        op.execute(drop_view_sql(name))


def _create(views) -> None:
    for _, create_sql in views:
        op.execute(create_sql)


def upgrade() -> None:
    _drop((*FIT_VIEWS_V3, *SUMMARY_VIEWS_V1))
    with op.batch_alter_table('forecast_result', schema=None, recreate='never') as batch_op:
        batch_op.add_column(sa.Column('warnings', sa.Text(), nullable=True))
    op.create_table('analysed_test',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('scheme_id', sa.Integer(), nullable=False),
    sa.Column('test_id', sa.String(length=100), nullable=False),
    sa.Column('content_sha256', sa.String(length=64), nullable=False),
    sa.ForeignKeyConstraint(['scheme_id'], ['scheme.id'], name=op.f('fk_analysed_test_scheme_id_scheme'),
                            ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_analysed_test')),
    sa.UniqueConstraint('scheme_id', 'test_id', name=op.f('uq_analysed_test_scheme_id_test_id'))
    )
    with op.batch_alter_table('analysed_test', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_analysed_test_scheme_id'), ['scheme_id'], unique=False)
    op.execute(BACKFILL)
    _create((*FIT_VIEWS_V4, *SUMMARY_VIEWS_V2))


def downgrade() -> None:
    _drop((*FIT_VIEWS_V4, *SUMMARY_VIEWS_V2))
    with op.batch_alter_table('analysed_test', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_analysed_test_scheme_id'))
    op.drop_table('analysed_test')
    with op.batch_alter_table('forecast_result', schema=None, recreate='never') as batch_op:
        batch_op.drop_column('warnings')
    _create((*FIT_VIEWS_V3, *SUMMARY_VIEWS_V1))
