"""Recovery and dilution forecasts: tables ``forecast_result``, ``forecast_point`` and
views ``forecast_curve``, ``forecast_summary`` (issue 14, docs/forecast.md).

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-16 08:30:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from models.forecast import FORECAST_VIEWS_V1
from models.views import drop_view_sql

revision: str = '0006'
down_revision: str | Sequence[str] | None = '0005'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('forecast_result',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('scheme_id', sa.Integer(), nullable=False),
    sa.Column('fit_id', sa.Integer(), nullable=False),
    sa.Column('geometry_name', sa.String(length=100), nullable=False),
    sa.Column('geometry_sha256', sa.String(length=64), nullable=False),
    sa.Column('length_unit', sa.String(length=8), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('message', sa.Text(), nullable=False),
    sa.Column('ore_area', sa.Float(), nullable=False),
    sa.Column('kg_per_drawn', sa.Float(), nullable=False),
    sa.Column('draws', sa.Integer(), nullable=False),
    sa.Column('samples', sa.Integer(), nullable=False),
    sa.Column('seed', sa.Integer(), nullable=False),
    sa.Column('covariance', sa.Text(), nullable=False),
    sa.Column('cutoff', sa.Float(), nullable=False),
    sa.Column('ore_grade', sa.Float(), nullable=True),
    sa.Column('waste_grade', sa.Float(), nullable=True),
    sa.Column('dilution_entry_drawn', sa.Float(), nullable=False),
    sa.Column('dilution_entry_x', sa.Float(), nullable=False),
    sa.Column('dilution_entry_z', sa.Float(), nullable=False),
    sa.Column('stop_drawn', sa.Float(), nullable=True),
    sa.Column('recovery_at_stop', sa.Float(), nullable=True),
    sa.Column('dilution_at_stop', sa.Float(), nullable=True),
    sa.Column('drawn_grade_at_stop', sa.Float(), nullable=True),
    sa.Column('metal_recovery_at_stop', sa.Float(), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.CheckConstraint("status IN ('ok', 'suspect', 'failed')", name=op.f('ck_forecast_result_status_valid')),
    sa.ForeignKeyConstraint(['fit_id'], ['fit_result.id'], name=op.f('fk_forecast_result_fit_id_fit_result'),
                            ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['scheme_id'], ['scheme.id'], name=op.f('fk_forecast_result_scheme_id_scheme'),
                            ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_forecast_result')),
    sa.UniqueConstraint('scheme_id', 'geometry_name', name=op.f('uq_forecast_result_scheme_id_geometry_name'))
    )
    with op.batch_alter_table('forecast_result', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_forecast_result_fit_id'), ['fit_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_forecast_result_scheme_id'), ['scheme_id'], unique=False)
    op.create_table('forecast_point',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('forecast_id', sa.Integer(), nullable=False),
    sa.Column('point', sa.Integer(), nullable=False),
    sa.Column('drawn', sa.Float(), nullable=False),
    sa.Column('drawn_mass_kg', sa.Float(), nullable=False),
    sa.Column('recovery', sa.Float(), nullable=False),
    sa.Column('dilution', sa.Float(), nullable=False),
    sa.Column('waste_fraction', sa.Float(), nullable=False),
    sa.Column('iez_area', sa.Float(), nullable=False),
    sa.Column('recovery_p05', sa.Float(), nullable=True),
    sa.Column('recovery_p50', sa.Float(), nullable=True),
    sa.Column('recovery_p95', sa.Float(), nullable=True),
    sa.Column('dilution_p05', sa.Float(), nullable=True),
    sa.Column('dilution_p50', sa.Float(), nullable=True),
    sa.Column('dilution_p95', sa.Float(), nullable=True),
    sa.Column('drawn_grade', sa.Float(), nullable=True),
    sa.ForeignKeyConstraint(['forecast_id'], ['forecast_result.id'],
                            name=op.f('fk_forecast_point_forecast_id_forecast_result'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_forecast_point'))
    )
    with op.batch_alter_table('forecast_point', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_forecast_point_forecast_id'), ['forecast_id'], unique=False)
    for _, create_sql in FORECAST_VIEWS_V1:
        op.execute(create_sql)


def downgrade() -> None:
    for name, _ in reversed(FORECAST_VIEWS_V1):
        op.execute(drop_view_sql(name))
    with op.batch_alter_table('forecast_point', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_forecast_point_forecast_id'))
    op.drop_table('forecast_point')
    with op.batch_alter_table('forecast_result', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_forecast_result_scheme_id'))
        batch_op.drop_index(batch_op.f('ix_forecast_result_fit_id'))
    op.drop_table('forecast_result')
