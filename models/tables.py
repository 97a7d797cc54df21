"""drawlab's tables (SQLAlchemy 2 typed ORM). Every length is in m, every mass in kg.

Keys: ``test.id`` is the surrogate key that child tables reference as ``test_pk``;
``test.test_id`` is the lab's own text identifier (e.g. ``D55-W40-R1``).
Only portable types are used, so the same schema runs on SQLite and PostgreSQL.
"""

from __future__ import annotations

import datetime as dt

from sqlalchemy import (
    Boolean,
    CheckConstraint,
    Date,
    DateTime,
    Float,
    ForeignKey,
    Integer,
    String,
    Text,
    UniqueConstraint,
    false,
)
from sqlalchemy.orm import Mapped, mapped_column, relationship

from models.base import Base
from pipeline.core.names import scheme_label  # one definition, free of SQLAlchemy: re-exported

#: Longest accepted ``test_id`` / ``marker_id`` (characters); the reader enforces it.
ID_MAX_LENGTH = 100

RUN_STEP_STATUSES = ("ran", "skipped", "failed")
RUN_STATUSES = ("running", "completed", "completed_with_failures", "interrupted")
WARNING_KINDS = ("none_drawn", "all_drawn", "step_mass", "outside_model", "inconsistent_step",
                 "duplicate_repetition", "scheme_joined", "unit_slip")


def utc_now() -> dt.datetime:
    """The current time as an aware UTC datetime."""
    return dt.datetime.now(dt.UTC)


def _label_default(context) -> str:
    row = context.get_current_parameters()
    return scheme_label(row["dip_deg"], row["ore_width_m"])


class Scheme(Base):
    """One experimental scheme: an ore body geometry (dip, width)."""

    __tablename__ = "scheme"
    __table_args__ = (UniqueConstraint("dip_deg", "ore_width_m"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    dip_deg: Mapped[float] = mapped_column(Float)  # degrees
    ore_width_m: Mapped[float] = mapped_column(Float)  # m
    # 'D55-W40': what people call the scheme; set from dip and width when not given
    label: Mapped[str] = mapped_column(String(32), unique=True, default=_label_default)

    tests: Mapped[list[Test]] = relationship(back_populates="scheme")


class Test(Base):
    """One isolated draw test: every field of test.toml, converted to SI (m, kg)."""

    __tablename__ = "test"
    __test__ = False  # not a pytest test class

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    test_id: Mapped[str] = mapped_column(String(ID_MAX_LENGTH), unique=True)
    scheme_id: Mapped[int] = mapped_column(ForeignKey("scheme.id"), index=True)
    repetition: Mapped[int] = mapped_column(Integer)
    length_unit: Mapped[str] = mapped_column(String(8))  # unit used in the files
    mass_unit: Mapped[str] = mapped_column(String(8))  # unit used in the files
    bulk_density_kg_m3: Mapped[float] = mapped_column(Float)  # kg/m^3
    model_thickness_m: Mapped[float] = mapped_column(Float)  # m
    repose_angle_deg: Mapped[float] = mapped_column(Float)  # degrees
    scale: Mapped[float] = mapped_column(Float)  # geometric scale 1:scale
    date: Mapped[dt.date] = mapped_column(Date)
    z_demarcation_m: Mapped[float | None] = mapped_column(Float)  # m
    drawpoint_width_m: Mapped[float | None] = mapped_column(Float)  # m
    # the ore body's walls at the drawpoint's level (x of each wall line, m; each rises at the dip)
    footwall_x0_m: Mapped[float | None] = mapped_column(Float)
    hanging_wall_x0_m: Mapped[float | None] = mapped_column(Float)
    operator: Mapped[str | None] = mapped_column(Text)
    notes: Mapped[str | None] = mapped_column(Text)
    content_sha256: Mapped[str] = mapped_column(String(64))  # of the three files
    source_path: Mapped[str] = mapped_column(Text)
    ingested_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utc_now)
    stale: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false())

    scheme: Mapped[Scheme] = relationship(back_populates="tests")


class Marker(Base):
    """One labelled marker: initial position (m) and the draw step that discharged it.

    Keyed by (test_pk, marker_id); on SQLite a WITHOUT ROWID table (one b-tree, faster
    bulk inserts).
    """

    __tablename__ = "marker"
    __table_args__ = {"sqlite_with_rowid": False}

    test_pk: Mapped[int] = mapped_column(ForeignKey("test.id", ondelete="CASCADE"), primary_key=True)
    marker_id: Mapped[str] = mapped_column(String(ID_MAX_LENGTH), primary_key=True)
    x0_m: Mapped[float] = mapped_column(Float)  # m, from the drawpoint centre
    z0_m: Mapped[float] = mapped_column(Float)  # m, above the drawpoint, > 0
    step: Mapped[int | None] = mapped_column(Integer)  # NULL: never drawn
    extra: Mapped[str | None] = mapped_column(Text)  # JSON object of unrecognised columns


class DrawStep(Base):
    """One draw step (weighing): its mass and the cumulative mass after it (kg).

    Keyed by (test_pk, step); on SQLite a WITHOUT ROWID table.
    """

    __tablename__ = "draw_step"
    __table_args__ = {"sqlite_with_rowid": False}

    test_pk: Mapped[int] = mapped_column(ForeignKey("test.id", ondelete="CASCADE"), primary_key=True)
    step: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)  # 1..n
    mass_kg: Mapped[float] = mapped_column(Float)  # kg drawn in this step, > 0
    cumulative_mass_kg: Mapped[float] = mapped_column(Float)  # kg drawn in steps 1..step
    extra: Mapped[str | None] = mapped_column(Text)  # JSON object of unrecognised columns


class RefusedInput(Base):
    """One refused test folder (or path) and why: kept even though the test is not stored.

    ``superseded_at``: when a later ingest of the same folder (stored, skipped or refused
    again) or a later store of the same test id answered it; NULL while it is current.
    """

    __tablename__ = "refused_input"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    test_id: Mapped[str | None] = mapped_column(Text)  # when it could be read
    path: Mapped[str] = mapped_column(Text)
    file: Mapped[str | None] = mapped_column(Text)  # test.toml, markers.csv, draws.csv
    line: Mapped[int | None] = mapped_column(Integer)  # 1-based
    field: Mapped[str | None] = mapped_column(Text)
    reason: Mapped[str] = mapped_column(Text)
    refused_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utc_now)
    superseded_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True))


class PipelineRun(Base):
    """One run of the pipeline."""

    __tablename__ = "pipeline_run"

    run_id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    started_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utc_now)
    finished_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True))
    status: Mapped[str] = mapped_column(String(32))  # RUN_STATUSES
    code_version: Mapped[str] = mapped_column(String(64))
    pid: Mapped[int | None] = mapped_column(Integer)  # the process running it, to tell a dead run
    hostname: Mapped[str | None] = mapped_column(Text)  # where that process runs
    out_dir: Mapped[str | None] = mapped_column(Text)  # its --out, absolute: grids under OUT/grids

    steps: Mapped[list[RunStep]] = relationship(back_populates="run")


class RunStep(Base):
    """One step of a pipeline run applied to one subject (e.g. a test or a scheme)."""

    __tablename__ = "run_step"
    __table_args__ = (
        CheckConstraint("status IN ('ran', 'skipped', 'failed')", name="status_valid"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("pipeline_run.run_id"), index=True)
    step: Mapped[str] = mapped_column(String(64))
    subject: Mapped[str] = mapped_column(Text)
    status: Mapped[str] = mapped_column(String(16))  # ran | skipped | failed
    reason: Mapped[str | None] = mapped_column(Text)
    seconds: Mapped[float | None] = mapped_column(Float)  # wall-clock seconds

    run: Mapped[PipelineRun] = relationship(back_populates="steps")


class TestWarning(Base):
    """A plausibility warning raised when a test was ingested: stored with the test, never a refusal."""

    __tablename__ = "ingest_warning"  # the view ``test_warning`` shows it with names
    __test__ = False  # not a pytest test class

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    test_pk: Mapped[int] = mapped_column(ForeignKey("test.id", ondelete="CASCADE"), index=True)
    kind: Mapped[str] = mapped_column(String(32))  # WARNING_KINDS
    file: Mapped[str | None] = mapped_column(Text)  # test.toml, markers.csv, draws.csv
    line: Mapped[int | None] = mapped_column(Integer)  # 1-based
    field: Mapped[str | None] = mapped_column(Text)
    message: Mapped[str] = mapped_column(Text)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utc_now)
