"""Experiment design: table ``design_prediction_row`` and view ``design_prediction``.

The default fit's predicted standard errors per scheme, layout and parameter
(``drawlab design``, docs/design.md).

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-16 08:30:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from models.design import DESIGN_VIEWS_V1
from models.views import drop_view_sql

revision: str = '0007'
down_revision: str | Sequence[str] | None = '0006'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('design_prediction_row',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('scheme_id', sa.Integer(), nullable=False),
    sa.Column('layout', sa.String(length=100), nullable=False),
    sa.Column('parameter', sa.String(length=16), nullable=False),
    sa.Column('predicted_se', sa.Float(), nullable=True),
    sa.Column('predicted_rel_se', sa.Float(), nullable=True),
    sa.Column('n_markers', sa.Integer(), nullable=False),
    sa.Column('repetitions', sa.Integer(), nullable=False),
    sa.Column('step_mass_kg', sa.Float(), nullable=True),
    sa.Column('length_unit', sa.String(length=8), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['scheme_id'], ['scheme.id'], name=op.f('fk_design_prediction_row_scheme_id_scheme'),
                            ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_design_prediction_row')),
    sa.UniqueConstraint('scheme_id', 'layout', 'parameter', name=op.f('uq_design_prediction_row_scheme_id_layout_parameter'))
    )
    with op.batch_alter_table('design_prediction_row', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_design_prediction_row_scheme_id'), ['scheme_id'], unique=False)
    for _, create_sql in DESIGN_VIEWS_V1:
        op.execute(create_sql)


def downgrade() -> None:
    for name, _ in reversed(DESIGN_VIEWS_V1):
        op.execute(drop_view_sql(name))
    with op.batch_alter_table('design_prediction_row', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_design_prediction_row_scheme_id'))
    op.drop_table('design_prediction_row')
