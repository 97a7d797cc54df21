"""Honest about the model: walls, laws not told apart, misfit markers.

- ``fit_result.beyond_wall_share`` and ``iez_comparison.beyond_wall_share``: the share of a
  fit's IEZ beyond the ore body's walls (largest over the draw heights, and per height);
- ``law_fit.indistinct_from``: the law the data cannot tell a law apart from;
- ``suspect_marker_row.kind`` may be ``misfit`` (a cluster the check ``residuals`` flagged);
- views ``scheme_fit``, ``scheme_fit_all`` and ``iez_agreement`` at V3, ``model_comparison``
  at V2 (docs/views.md).

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-18 17:30:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from models.analysis_views import ANALYSIS_VIEWS_V2, ANALYSIS_VIEWS_V3, COMPARISON_VIEWS_V1, COMPARISON_VIEWS_V2
from models.views import drop_view_sql

revision: str = '0009'
down_revision: str | Sequence[str] | None = '0008'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _drop(views) -> None:  # SQLite: a batch rebuild of a table a view reads fails
    for name, _ in reversed(views):
        op.execute(drop_view_sql(name))


def _create(views) -> None:
    for _, create_sql in views:
        op.execute(create_sql)


def upgrade() -> None:
    _drop((*ANALYSIS_VIEWS_V2, *COMPARISON_VIEWS_V1))
    with op.batch_alter_table('fit_result', schema=None, recreate='never') as batch_op:
        batch_op.add_column(sa.Column('beyond_wall_share', sa.Float(), nullable=True))
    with op.batch_alter_table('iez_comparison', schema=None, recreate='never') as batch_op:
        batch_op.add_column(sa.Column('beyond_wall_share', sa.Float(), nullable=True))
    with op.batch_alter_table('law_fit', schema=None, recreate='never') as batch_op:
        batch_op.add_column(sa.Column('indistinct_from', sa.String(length=16), nullable=True))
    with op.batch_alter_table('suspect_marker_row', schema=None) as batch_op:
        batch_op.drop_constraint(batch_op.f('ck_suspect_marker_row_kind_valid'), type_='check')
        batch_op.create_check_constraint(batch_op.f('ck_suspect_marker_row_kind_valid'),
                                         "kind IN ('misread', 'lost', 'misfit')")
    _create((*ANALYSIS_VIEWS_V3, *COMPARISON_VIEWS_V2))


def downgrade() -> None:
    _drop((*ANALYSIS_VIEWS_V3, *COMPARISON_VIEWS_V2))
    op.execute("DELETE FROM suspect_marker_row WHERE kind = 'misfit'")  # no older kind says what they are
    with op.batch_alter_table('suspect_marker_row', schema=None) as batch_op:
        batch_op.drop_constraint(batch_op.f('ck_suspect_marker_row_kind_valid'), type_='check')
        batch_op.create_check_constraint(batch_op.f('ck_suspect_marker_row_kind_valid'), "kind IN ('misread', 'lost')")
    with op.batch_alter_table('law_fit', schema=None, recreate='never') as batch_op:
        batch_op.drop_column('indistinct_from')
    with op.batch_alter_table('iez_comparison', schema=None, recreate='never') as batch_op:
        batch_op.drop_column('beyond_wall_share')
    with op.batch_alter_table('fit_result', schema=None, recreate='never') as batch_op:
        batch_op.drop_column('beyond_wall_share')
    _create((*ANALYSIS_VIEWS_V2, *COMPARISON_VIEWS_V1))
