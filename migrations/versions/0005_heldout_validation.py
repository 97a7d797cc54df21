"""Held-out check: tables ``heldout_check`` and ``marker_residual_row``, views
``scheme_validation`` and ``marker_residual``.

Leave-one-repetition-out PITs of the default two-zone fit (and the preferred law) and
the pooled fit's randomized quantile residuals (``pipeline.validation``, docs/views.md).

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-16 08:30:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from models.validation import VALIDATION_VIEWS_V1
from models.views import drop_view_sql

revision: str = '0005'
down_revision: str | Sequence[str] | None = '0004'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('heldout_check',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('scheme_id', sa.Integer(), nullable=False),
    sa.Column('model', sa.String(length=16), nullable=False),
    sa.Column('n_folds', sa.Integer(), nullable=False),
    sa.Column('n_markers', sa.Integer(), nullable=False),
    sa.Column('heldout_coverage_90', sa.Float(), nullable=True),
    sa.Column('heldout_log_score', sa.Float(), nullable=True),
    sa.Column('ks_statistic', sa.Float(), nullable=True),
    sa.Column('ks_p_value', sa.Float(), nullable=True),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('message', sa.Text(), nullable=False),
    sa.Column('seconds', sa.Float(), nullable=False),
    sa.Column('inputs_sha256', sa.String(length=64), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.CheckConstraint("status IN ('ok', 'suspect', 'failed')", name=op.f('ck_heldout_check_status_valid')),
    sa.ForeignKeyConstraint(['scheme_id'], ['scheme.id'], name=op.f('fk_heldout_check_scheme_id_scheme'),
                            ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_heldout_check')),
    sa.UniqueConstraint('scheme_id', 'model', name=op.f('uq_heldout_check_scheme_id_model'))
    )
    with op.batch_alter_table('heldout_check', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_heldout_check_scheme_id'), ['scheme_id'], unique=False)
    op.create_table('marker_residual_row',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('scheme_id', sa.Integer(), nullable=False),
    sa.Column('test_pk', sa.Integer(), nullable=False),
    sa.Column('marker_id', sa.String(length=100), nullable=False),
    sa.Column('pit', sa.Float(), nullable=True),
    sa.Column('residual', sa.Float(), nullable=True),
    sa.Column('heldout_pit', sa.Float(), nullable=True),
    sa.Column('heldout_residual', sa.Float(), nullable=True),
    sa.ForeignKeyConstraint(['scheme_id'], ['scheme.id'], name=op.f('fk_marker_residual_row_scheme_id_scheme'),
                            ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['test_pk'], ['test.id'], name=op.f('fk_marker_residual_row_test_pk_test'),
                            ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_marker_residual_row'))
    )
    with op.batch_alter_table('marker_residual_row', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_marker_residual_row_scheme_id'), ['scheme_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_marker_residual_row_test_pk'), ['test_pk'], unique=False)
    for _, create_sql in VALIDATION_VIEWS_V1:
        op.execute(create_sql)


def downgrade() -> None:
    for name, _ in reversed(VALIDATION_VIEWS_V1):
        op.execute(drop_view_sql(name))
    with op.batch_alter_table('marker_residual_row', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_marker_residual_row_test_pk'))
        batch_op.drop_index(batch_op.f('ix_marker_residual_row_scheme_id'))
    op.drop_table('marker_residual_row')
    with op.batch_alter_table('heldout_check', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_heldout_check_scheme_id'))
    op.drop_table('heldout_check')
