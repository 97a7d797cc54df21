"""Stope design: tables ``stope_result``, ``stope_level_row``, ``stope_candidate`` and views
``stope_level``, ``stope_summary``, ``stope_search`` (issue 27, docs/stope.md).

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-18 18:20:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from models.stope import STOPE_VIEWS_V1
from models.views import drop_view_sql

revision: str = '0010'
down_revision: str | Sequence[str] | None = '0009'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('stope_result',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('scheme_id', sa.Integer(), nullable=False),
    sa.Column('fit_id', sa.Integer(), nullable=False),
    sa.Column('layout_name', sa.String(length=100), nullable=False),
    sa.Column('layout_sha256', sa.String(length=64), nullable=False),
    sa.Column('length_unit', sa.String(length=8), nullable=False),
    sa.Column('scale', sa.Float(), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('message', sa.Text(), nullable=False),
    sa.Column('searched', sa.Boolean(), nullable=False),
    sa.Column('sublevels', sa.Integer(), nullable=False),
    sa.Column('sublevel_interval', sa.Float(), nullable=False),
    sa.Column('cutoff', sa.Float(), nullable=False),
    sa.Column('resolution', sa.Integer(), nullable=False),
    sa.Column('increments', sa.Integer(), nullable=False),
    sa.Column('samples', sa.Integer(), nullable=False),
    sa.Column('seed', sa.Integer(), nullable=False),
    sa.Column('covariance', sa.Text(), nullable=False),
    sa.Column('ore_grade', sa.Float(), nullable=True),
    sa.Column('waste_grade', sa.Float(), nullable=True),
    sa.Column('ore_in_place', sa.Float(), nullable=False),
    sa.Column('recovery', sa.Float(), nullable=False),
    sa.Column('dilution', sa.Float(), nullable=False),
    sa.Column('recovery_p05', sa.Float(), nullable=True),
    sa.Column('recovery_p95', sa.Float(), nullable=True),
    sa.Column('dilution_p05', sa.Float(), nullable=True),
    sa.Column('dilution_p95', sa.Float(), nullable=True),
    sa.Column('metal_recovery', sa.Float(), nullable=True),
    sa.Column('ore_left', sa.Float(), nullable=False),
    sa.Column('balance_error', sa.Float(), nullable=True),
    sa.Column('dilution_limit', sa.Float(), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.CheckConstraint("status IN ('ok', 'suspect', 'failed')", name=op.f('ck_stope_result_status_valid')),
    sa.ForeignKeyConstraint(['fit_id'], ['fit_result.id'], name=op.f('fk_stope_result_fit_id_fit_result'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['scheme_id'], ['scheme.id'], name=op.f('fk_stope_result_scheme_id_scheme'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_stope_result')),
    sa.UniqueConstraint('scheme_id', 'layout_name', name=op.f('uq_stope_result_scheme_id_layout_name'))
    )
    with op.batch_alter_table('stope_result', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_stope_result_fit_id'), ['fit_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_stope_result_scheme_id'), ['scheme_id'], unique=False)

    op.create_table('stope_candidate',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('stope_id', sa.Integer(), nullable=False),
    sa.Column('sublevel_interval', sa.Float(), nullable=False),
    sa.Column('drift_offset', sa.Float(), nullable=False),
    sa.Column('cutoff', sa.Float(), nullable=False),
    sa.Column('recovery', sa.Float(), nullable=False),
    sa.Column('dilution', sa.Float(), nullable=False),
    sa.Column('metal_recovery', sa.Float(), nullable=True),
    sa.Column('sublevels_reached', sa.Integer(), nullable=False),
    sa.Column('pareto', sa.Boolean(), nullable=False),
    sa.Column('best', sa.Boolean(), nullable=False),
    sa.ForeignKeyConstraint(['stope_id'], ['stope_result.id'], name=op.f('fk_stope_candidate_stope_id_stope_result'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_stope_candidate'))
    )
    with op.batch_alter_table('stope_candidate', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_stope_candidate_stope_id'), ['stope_id'], unique=False)

    op.create_table('stope_level_row',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('stope_id', sa.Integer(), nullable=False),
    sa.Column('sublevel', sa.Integer(), nullable=False),
    sa.Column('drawpoint_x', sa.Float(), nullable=False),
    sa.Column('drawpoint_z', sa.Float(), nullable=False),
    sa.Column('drift_offset', sa.Float(), nullable=False),
    sa.Column('slice_ore', sa.Float(), nullable=False),
    sa.Column('drawn', sa.Float(), nullable=False),
    sa.Column('reached_cutoff', sa.Boolean(), nullable=False),
    sa.Column('ore_drawn', sa.Float(), nullable=False),
    sa.Column('waste_drawn', sa.Float(), nullable=False),
    sa.Column('iez_area', sa.Float(), nullable=True),
    sa.Column('recovery', sa.Float(), nullable=True),
    sa.Column('dilution', sa.Float(), nullable=True),
    sa.Column('recovery_cum', sa.Float(), nullable=False),
    sa.Column('dilution_cum', sa.Float(), nullable=False),
    sa.Column('ore_left', sa.Float(), nullable=False),
    sa.Column('ore_left_footwall', sa.Float(), nullable=False),
    sa.Column('drawn_grade', sa.Float(), nullable=True),
    sa.Column('balance_error', sa.Float(), nullable=True),
    sa.Column('recovery_p05', sa.Float(), nullable=True),
    sa.Column('recovery_p50', sa.Float(), nullable=True),
    sa.Column('recovery_p95', sa.Float(), nullable=True),
    sa.Column('dilution_p05', sa.Float(), nullable=True),
    sa.Column('dilution_p50', sa.Float(), nullable=True),
    sa.Column('dilution_p95', sa.Float(), nullable=True),
    sa.Column('recovery_cum_p05', sa.Float(), nullable=True),
    sa.Column('recovery_cum_p95', sa.Float(), nullable=True),
    sa.Column('dilution_cum_p05', sa.Float(), nullable=True),
    sa.Column('dilution_cum_p95', sa.Float(), nullable=True),
    sa.ForeignKeyConstraint(['stope_id'], ['stope_result.id'], name=op.f('fk_stope_level_row_stope_id_stope_result'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_stope_level_row')),
    sa.UniqueConstraint('stope_id', 'sublevel', name=op.f('uq_stope_level_row_stope_id_sublevel'))
    )
    with op.batch_alter_table('stope_level_row', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_stope_level_row_stope_id'), ['stope_id'], unique=False)
    for _, create_sql in STOPE_VIEWS_V1:
        op.execute(create_sql)


def downgrade() -> None:
    for name, _ in reversed(STOPE_VIEWS_V1):
        op.execute(drop_view_sql(name))
    with op.batch_alter_table('stope_level_row', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_stope_level_row_stope_id'))

    op.drop_table('stope_level_row')
    with op.batch_alter_table('stope_candidate', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_stope_candidate_stope_id'))

    op.drop_table('stope_candidate')
    with op.batch_alter_table('stope_result', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_stope_result_scheme_id'))
        batch_op.drop_index(batch_op.f('ix_stope_result_fit_id'))

    op.drop_table('stope_result')
