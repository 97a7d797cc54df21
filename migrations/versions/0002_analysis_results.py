"""Analysis results: fits, IEZ boundary points, their agreement; four views.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13 01:46:24.891197
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from models.analysis_views import ANALYSIS_VIEWS_V1
from models.views import drop_view_sql

revision: str = '0002'
down_revision: str | Sequence[str] | None = '0001'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('iez_comparison',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('scheme_id', sa.Integer(), nullable=False),
    sa.Column('method', sa.String(length=16), nullable=False),
    sa.Column('height_m', sa.Float(), nullable=False),
    sa.Column('n_levels', sa.Integer(), nullable=False),
    sa.Column('mean_distance_m', sa.Float(), nullable=True),
    sa.Column('max_distance_m', sa.Float(), nullable=True),
    sa.Column('overlap', sa.Float(), nullable=True),
    sa.ForeignKeyConstraint(['scheme_id'], ['scheme.id'], name=op.f('fk_iez_comparison_scheme_id_scheme'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_iez_comparison'))
    )
    with op.batch_alter_table('iez_comparison', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_iez_comparison_scheme_id'), ['scheme_id'], unique=False)

    op.create_table('fit_result',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('scheme_id', sa.Integer(), nullable=False),
    sa.Column('test_pk', sa.Integer(), nullable=True),
    sa.Column('method', sa.String(length=16), nullable=False),
    sa.Column('is_default', sa.Boolean(), server_default=sa.false(), nullable=False),
    sa.Column('length_unit', sa.String(length=8), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('message', sa.Text(), nullable=False),
    sa.Column('n_tests', sa.Integer(), nullable=False),
    sa.Column('n_markers', sa.Integer(), nullable=False),
    sa.Column('n_drawn', sa.Integer(), nullable=False),
    sa.Column('z_l', sa.Float(), nullable=True),
    sa.Column('z_l_source', sa.String(length=16), nullable=False),
    sa.Column('z_l_low', sa.Float(), nullable=True),
    sa.Column('z_l_high', sa.Float(), nullable=True),
    sa.Column('alpha', sa.Float(), nullable=True),
    sa.Column('alpha_se', sa.Float(), nullable=True),
    sa.Column('alpha_ci_low', sa.Float(), nullable=True),
    sa.Column('alpha_ci_high', sa.Float(), nullable=True),
    sa.Column('beta', sa.Float(), nullable=True),
    sa.Column('beta_se', sa.Float(), nullable=True),
    sa.Column('beta_ci_low', sa.Float(), nullable=True),
    sa.Column('beta_ci_high', sa.Float(), nullable=True),
    sa.Column('alpha1', sa.Float(), nullable=True),
    sa.Column('alpha1_se', sa.Float(), nullable=True),
    sa.Column('alpha1_ci_low', sa.Float(), nullable=True),
    sa.Column('alpha1_ci_high', sa.Float(), nullable=True),
    sa.Column('beta1', sa.Float(), nullable=True),
    sa.Column('beta1_se', sa.Float(), nullable=True),
    sa.Column('beta1_ci_low', sa.Float(), nullable=True),
    sa.Column('beta1_ci_high', sa.Float(), nullable=True),
    sa.Column('f', sa.Float(), nullable=True),
    sa.Column('f_se', sa.Float(), nullable=True),
    sa.Column('f_ci_low', sa.Float(), nullable=True),
    sa.Column('f_ci_high', sa.Float(), nullable=True),
    sa.Column('sigma', sa.Float(), nullable=True),
    sa.Column('sigma_se', sa.Float(), nullable=True),
    sa.Column('sigma_ci_low', sa.Float(), nullable=True),
    sa.Column('sigma_ci_high', sa.Float(), nullable=True),
    sa.Column('r_a', sa.Float(), nullable=True),
    sa.Column('r_b', sa.Float(), nullable=True),
    sa.Column('objective', sa.Float(), nullable=True),
    sa.Column('n_evaluations', sa.Integer(), nullable=False),
    sa.Column('seconds', sa.Float(), nullable=False),
    sa.Column('inputs_sha256', sa.String(length=64), nullable=False),
    sa.Column('code_version', sa.String(length=64), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.CheckConstraint("status IN ('ok', 'boundary', 'failed')", name=op.f('ck_fit_result_status_valid')),
    sa.CheckConstraint("z_l_source IN ('given', 'estimated')", name=op.f('ck_fit_result_z_l_source_valid')),
    sa.ForeignKeyConstraint(['scheme_id'], ['scheme.id'], name=op.f('fk_fit_result_scheme_id_scheme'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['test_pk'], ['test.id'], name=op.f('fk_fit_result_test_pk_test'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_fit_result'))
    )
    with op.batch_alter_table('fit_result', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_fit_result_scheme_id'), ['scheme_id'], unique=False)

    op.create_table('iez_boundary_point',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('scheme_id', sa.Integer(), nullable=False),
    sa.Column('test_pk', sa.Integer(), nullable=True),
    sa.Column('source', sa.String(length=16), nullable=False),
    sa.Column('method', sa.String(length=16), nullable=True),
    sa.Column('height_m', sa.Float(), nullable=False),
    sa.Column('z_m', sa.Float(), nullable=False),
    sa.Column('x_left_m', sa.Float(), nullable=False),
    sa.Column('x_right_m', sa.Float(), nullable=False),
    sa.Column('q_f_m2', sa.Float(), nullable=True),
    sa.CheckConstraint("source IN ('experimental', 'theoretical')", name=op.f('ck_iez_boundary_point_source_valid')),
    sa.ForeignKeyConstraint(['scheme_id'], ['scheme.id'], name=op.f('fk_iez_boundary_point_scheme_id_scheme'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['test_pk'], ['test.id'], name=op.f('fk_iez_boundary_point_test_pk_test'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_iez_boundary_point'))
    )
    with op.batch_alter_table('iez_boundary_point', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_iez_boundary_point_scheme_id'), ['scheme_id'], unique=False)
    for _, create_sql in ANALYSIS_VIEWS_V1:
        op.execute(create_sql)


def downgrade() -> None:
    for name, _ in reversed(ANALYSIS_VIEWS_V1):
        op.execute(drop_view_sql(name))
    with op.batch_alter_table('iez_boundary_point', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_iez_boundary_point_scheme_id'))

    op.drop_table('iez_boundary_point')
    with op.batch_alter_table('fit_result', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_fit_result_scheme_id'))

    op.drop_table('fit_result')
    with op.batch_alter_table('iez_comparison', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_iez_comparison_scheme_id'))

    op.drop_table('iez_comparison')
