"""Scheme labels in every view, ingest warnings, robust-fit results, run ownership.

- ``scheme.label`` ('D55-W40'), unique, backfilled from dip and width;
- ``pipeline_run.pid`` / ``hostname``: which process runs it, so a dead run can be told;
- ``fit_result``: status ``suspect``, contamination estimates, the failed checks;
- tables ``ingest_warning`` and ``suspect_marker_row``;
- views recreated at V2 (a ``scheme`` column), new views ``test_warning`` and ``suspect_marker``.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-16 04:40:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from models.analysis_views import ANALYSIS_VIEWS_V1, ANALYSIS_VIEWS_V2
from models.tables import scheme_label
from models.views import VIEWS_V1, VIEWS_V2, drop_view_sql

revision: str = '0003'
down_revision: str | Sequence[str] | None = '0002'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_CONTAMINATION = [f"{p}{suffix}" for p in ("p_misread", "p_lost") for suffix in ("", "_se", "_ci_low", "_ci_high")]


def _drop_views(views) -> None:  # SQLite: a batch rebuild of a table a view reads fails
    for name, _ in reversed(views):
        op.execute(drop_view_sql(name))


def _create_views(views) -> None:
    for _, create_sql in views:
        op.execute(create_sql)


def upgrade() -> None:
    _drop_views((*VIEWS_V1, *ANALYSIS_VIEWS_V1))

    op.add_column('scheme', sa.Column('label', sa.String(length=32), nullable=True))
    connection = op.get_bind()
    for scheme_id, dip, width in connection.execute(sa.text("SELECT id, dip_deg, ore_width_m FROM scheme")).all():
        connection.execute(sa.text("UPDATE scheme SET label = :label WHERE id = :id"),
                           {"label": scheme_label(dip, width), "id": scheme_id})
    with op.batch_alter_table('scheme', schema=None) as batch_op:
        batch_op.alter_column('label', existing_type=sa.String(length=32), nullable=False)
        batch_op.create_unique_constraint(batch_op.f('uq_scheme_label'), ['label'])

    op.add_column('pipeline_run', sa.Column('pid', sa.Integer(), nullable=True))
    op.add_column('pipeline_run', sa.Column('hostname', sa.Text(), nullable=True))

    with op.batch_alter_table('fit_result', schema=None) as batch_op:
        for name in _CONTAMINATION:
            batch_op.add_column(sa.Column(name, sa.Float(), nullable=True))
        batch_op.add_column(sa.Column('failed_checks', sa.Text(), nullable=True))
        batch_op.drop_constraint(batch_op.f('ck_fit_result_status_valid'), type_='check')
        batch_op.create_check_constraint(batch_op.f('ck_fit_result_status_valid'),
                                         "status IN ('ok', 'suspect', 'boundary', 'failed')")

    op.create_table('ingest_warning',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('test_pk', sa.Integer(), nullable=False),
    sa.Column('kind', sa.String(length=32), nullable=False),
    sa.Column('file', sa.Text(), nullable=True),
    sa.Column('line', sa.Integer(), nullable=True),
    sa.Column('field', sa.Text(), nullable=True),
    sa.Column('message', sa.Text(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['test_pk'], ['test.id'], name=op.f('fk_ingest_warning_test_pk_test'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_ingest_warning'))
    )
    with op.batch_alter_table('ingest_warning', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_ingest_warning_test_pk'), ['test_pk'], unique=False)

    op.create_table('suspect_marker_row',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('fit_id', sa.Integer(), nullable=False),
    sa.Column('test_pk', sa.Integer(), nullable=False),
    sa.Column('marker_id', sa.String(length=100), nullable=False),
    sa.Column('kind', sa.String(length=16), nullable=False),
    sa.Column('recorded_step', sa.Integer(), nullable=True),
    sa.Column('expected_step_low', sa.Integer(), nullable=True),
    sa.Column('expected_step_high', sa.Integer(), nullable=True),
    sa.Column('probability', sa.Float(), nullable=False),
    sa.CheckConstraint("kind IN ('misread', 'lost')", name=op.f('ck_suspect_marker_row_kind_valid')),
    sa.ForeignKeyConstraint(['fit_id'], ['fit_result.id'], name=op.f('fk_suspect_marker_row_fit_id_fit_result'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['test_pk'], ['test.id'], name=op.f('fk_suspect_marker_row_test_pk_test'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_suspect_marker_row'))
    )
    with op.batch_alter_table('suspect_marker_row', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_suspect_marker_row_fit_id'), ['fit_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_suspect_marker_row_test_pk'), ['test_pk'], unique=False)

    _create_views((*VIEWS_V2, *ANALYSIS_VIEWS_V2))


def downgrade() -> None:
    _drop_views((*VIEWS_V2, *ANALYSIS_VIEWS_V2))
    with op.batch_alter_table('suspect_marker_row', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_suspect_marker_row_test_pk'))
        batch_op.drop_index(batch_op.f('ix_suspect_marker_row_fit_id'))
    op.drop_table('suspect_marker_row')
    with op.batch_alter_table('ingest_warning', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_ingest_warning_test_pk'))
    op.drop_table('ingest_warning')

    op.execute("UPDATE fit_result SET status = 'boundary' WHERE status = 'suspect'")  # the nearest old status
    with op.batch_alter_table('fit_result', schema=None) as batch_op:
        batch_op.drop_constraint(batch_op.f('ck_fit_result_status_valid'), type_='check')
        batch_op.create_check_constraint(batch_op.f('ck_fit_result_status_valid'),
                                         "status IN ('ok', 'boundary', 'failed')")
        batch_op.drop_column('failed_checks')
        for name in reversed(_CONTAMINATION):
            batch_op.drop_column(name)

    with op.batch_alter_table('pipeline_run', schema=None) as batch_op:
        batch_op.drop_column('hostname')
        batch_op.drop_column('pid')
    with op.batch_alter_table('scheme', schema=None) as batch_op:
        batch_op.drop_constraint(batch_op.f('uq_scheme_label'), type_='unique')
        batch_op.drop_column('label')

    _create_views((*VIEWS_V1, *ANALYSIS_VIEWS_V1))
