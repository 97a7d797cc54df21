"""Initial schema: schemes, tests, markers, draw steps, refusals, pipeline runs; two views.

Revision ID: 0001
Revises:
Create Date: 2026-12-13
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from models.views import VIEWS_V1, drop_view_sql

revision: str = "0001"
down_revision: str | Sequence[str] | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "pipeline_run",
        sa.Column("run_id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("status", sa.String(length=32), nullable=False),
        sa.Column("code_version", sa.String(length=64), nullable=False),
        sa.PrimaryKeyConstraint("run_id", name=op.f("pk_pipeline_run")),
    )
    op.create_table(
        "refused_input",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("test_id", sa.Text(), nullable=True),
        sa.Column("path", sa.Text(), nullable=False),
        sa.Column("file", sa.Text(), nullable=True),
        sa.Column("line", sa.Integer(), nullable=True),
        sa.Column("field", sa.Text(), nullable=True),
        sa.Column("reason", sa.Text(), nullable=False),
        sa.Column("refused_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_refused_input")),
    )
    op.create_table(
        "scheme",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("dip_deg", sa.Float(), nullable=False),
        sa.Column("ore_width_m", sa.Float(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_scheme")),
        sa.UniqueConstraint("dip_deg", "ore_width_m", name=op.f("uq_scheme_dip_deg_ore_width_m")),
    )
    op.create_table(
        "run_step",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.Column("step", sa.String(length=64), nullable=False),
        sa.Column("subject", sa.Text(), nullable=False),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("reason", sa.Text(), nullable=True),
        sa.Column("seconds", sa.Float(), nullable=True),
        sa.CheckConstraint(
            "status IN ('ran', 'skipped', 'failed')", name=op.f("ck_run_step_status_valid")
        ),
        sa.ForeignKeyConstraint(
            ["run_id"], ["pipeline_run.run_id"], name=op.f("fk_run_step_run_id_pipeline_run")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_run_step")),
    )
    op.create_index(op.f("ix_run_step_run_id"), "run_step", ["run_id"], unique=False)
    op.create_table(
        "test",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("test_id", sa.String(length=100), nullable=False),
        sa.Column("scheme_id", sa.Integer(), nullable=False),
        sa.Column("repetition", sa.Integer(), nullable=False),
        sa.Column("length_unit", sa.String(length=8), nullable=False),
        sa.Column("mass_unit", sa.String(length=8), nullable=False),
        sa.Column("bulk_density_kg_m3", sa.Float(), nullable=False),
        sa.Column("model_thickness_m", sa.Float(), nullable=False),
        sa.Column("repose_angle_deg", sa.Float(), nullable=False),
        sa.Column("scale", sa.Float(), nullable=False),
        sa.Column("date", sa.Date(), nullable=False),
        sa.Column("z_demarcation_m", sa.Float(), nullable=True),
        sa.Column("drawpoint_width_m", sa.Float(), nullable=True),
        sa.Column("operator", sa.Text(), nullable=True),
        sa.Column("notes", sa.Text(), nullable=True),
        sa.Column("content_sha256", sa.String(length=64), nullable=False),
        sa.Column("source_path", sa.Text(), nullable=False),
        sa.Column("ingested_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("stale", sa.Boolean(), server_default=sa.false(), nullable=False),
        sa.ForeignKeyConstraint(["scheme_id"], ["scheme.id"], name=op.f("fk_test_scheme_id_scheme")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_test")),
        sa.UniqueConstraint("test_id", name=op.f("uq_test_test_id")),
    )
    op.create_index(op.f("ix_test_scheme_id"), "test", ["scheme_id"], unique=False)
    op.create_table(
        "draw_step",
        sa.Column("test_pk", sa.Integer(), nullable=False),
        sa.Column("step", sa.Integer(), autoincrement=False, nullable=False),
        sa.Column("mass_kg", sa.Float(), nullable=False),
        sa.Column("cumulative_mass_kg", sa.Float(), nullable=False),
        sa.Column("extra", sa.Text(), nullable=True),
        sa.ForeignKeyConstraint(
            ["test_pk"], ["test.id"], name=op.f("fk_draw_step_test_pk_test"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("test_pk", "step", name=op.f("pk_draw_step")),
        sqlite_with_rowid=False,
    )
    op.create_table(
        "marker",
        sa.Column("test_pk", sa.Integer(), nullable=False),
        sa.Column("marker_id", sa.String(length=100), nullable=False),
        sa.Column("x0_m", sa.Float(), nullable=False),
        sa.Column("z0_m", sa.Float(), nullable=False),
        sa.Column("step", sa.Integer(), nullable=True),
        sa.Column("extra", sa.Text(), nullable=True),
        sa.ForeignKeyConstraint(
            ["test_pk"], ["test.id"], name=op.f("fk_marker_test_pk_test"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("test_pk", "marker_id", name=op.f("pk_marker")),
        sqlite_with_rowid=False,
    )
    for _name, create_sql in VIEWS_V1:
        op.execute(create_sql)


def downgrade() -> None:
    for name, _create_sql in reversed(VIEWS_V1):
        op.execute(drop_view_sql(name))
    op.drop_table("marker")
    op.drop_table("draw_step")
    op.drop_index(op.f("ix_test_scheme_id"), table_name="test")
    op.drop_table("test")
    op.drop_index(op.f("ix_run_step_run_id"), table_name="run_step")
    op.drop_table("run_step")
    op.drop_table("scheme")
    op.drop_table("refused_input")
    op.drop_table("pipeline_run")
