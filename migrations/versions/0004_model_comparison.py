"""Competing flow laws: table ``law_fit`` and view ``model_comparison``.

Every flow law fitted to a scheme's pooled markers and ranked by AIC
(``pipeline.comparison``, docs/laws.md); written by the analysis for every scheme.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-16 05:30:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from models.analysis_views import COMPARISON_VIEWS_V1
from models.views import drop_view_sql

revision: str = '0004'
down_revision: str | Sequence[str] | None = '0003'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('law_fit',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('scheme_id', sa.Integer(), nullable=False),
    sa.Column('model', sa.String(length=16), nullable=False),
    sa.Column('length_unit', sa.String(length=8), nullable=False),
    sa.Column('n_parameters', sa.Integer(), nullable=False),
    sa.Column('n_observations', sa.Integer(), nullable=False),
    sa.Column('loglik', sa.Float(), nullable=True),
    sa.Column('aic', sa.Float(), nullable=True),
    sa.Column('bic', sa.Float(), nullable=True),
    sa.Column('delta_aic', sa.Float(), nullable=True),
    sa.Column('akaike_weight', sa.Float(), nullable=False),
    sa.Column('preferred', sa.Boolean(), server_default=sa.false(), nullable=False),
    sa.Column('lrt_against', sa.String(length=16), nullable=True),
    sa.Column('lrt_p_value', sa.Float(), nullable=True),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('message', sa.Text(), nullable=False),
    sa.Column('parameters', sa.Text(), nullable=False),
    sa.Column('inputs_sha256', sa.String(length=64), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.CheckConstraint("status IN ('ok', 'suspect', 'boundary', 'failed')", name=op.f('ck_law_fit_status_valid')),
    sa.ForeignKeyConstraint(['scheme_id'], ['scheme.id'], name=op.f('fk_law_fit_scheme_id_scheme'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_law_fit')),
    sa.UniqueConstraint('scheme_id', 'model', name=op.f('uq_law_fit_scheme_id_model'))
    )
    with op.batch_alter_table('law_fit', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_law_fit_scheme_id'), ['scheme_id'], unique=False)
    for _, create_sql in COMPARISON_VIEWS_V1:
        op.execute(create_sql)


def downgrade() -> None:
    for name, _ in reversed(COMPARISON_VIEWS_V1):
        op.execute(drop_view_sql(name))
    with op.batch_alter_table('law_fit', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_law_fit_scheme_id'))
    op.drop_table('law_fit')
