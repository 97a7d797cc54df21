"""Tables of stope designs (``pipeline.model.stope``, docs/stope.md).

One ``stope_result`` per scheme and layout name (re-running replaces it with its rows),
made from the scheme's default pooled fit: a refit deletes the fit row and, by the
foreign key, its stopes. Lengths are in ``length_unit`` (the layout's, at the mine's
size), areas and drawn quantities in ``length_unit`` squared per unit thickness; the
figures are fractions. NaN is never stored: a missing figure is NULL.
"""

from __future__ import annotations

import datetime as dt

from sqlalchemy import Boolean, CheckConstraint, DateTime, Float, ForeignKey, Integer, String, Text, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from models.base import Base
from models.tables import utc_now


class StopeResult(Base):
    """A scheme's stope on one layout: settings, cumulative figures, status."""

    __tablename__ = "stope_result"
    __table_args__ = (
        CheckConstraint("status IN ('ok', 'suspect', 'failed')", name="status_valid"),
        UniqueConstraint("scheme_id", "layout_name"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    scheme_id: Mapped[int] = mapped_column(ForeignKey("scheme.id", ondelete="CASCADE"), index=True)
    fit_id: Mapped[int] = mapped_column(ForeignKey("fit_result.id", ondelete="CASCADE"), index=True)
    layout_name: Mapped[str] = mapped_column(String(100))
    layout_sha256: Mapped[str] = mapped_column(String(64))
    length_unit: Mapped[str] = mapped_column(String(8))  # the layout's unit
    scale: Mapped[float] = mapped_column(Float)  # lab model 1 : scale
    status: Mapped[str] = mapped_column(String(16))
    message: Mapped[str] = mapped_column(Text)
    searched: Mapped[bool] = mapped_column(Boolean)  # whether the layout tracked is the search's best
    sublevels: Mapped[int] = mapped_column(Integer)
    sublevel_interval: Mapped[float] = mapped_column(Float)  # H of the layout tracked
    cutoff: Mapped[float] = mapped_column(Float)
    resolution: Mapped[int] = mapped_column(Integer)  # cells across the ore's width
    increments: Mapped[int] = mapped_column(Integer)
    samples: Mapped[int] = mapped_column(Integer)
    seed: Mapped[int] = mapped_column(Integer)
    covariance: Mapped[str] = mapped_column(Text)
    ore_grade: Mapped[float | None] = mapped_column(Float)
    waste_grade: Mapped[float | None] = mapped_column(Float)
    ore_in_place: Mapped[float] = mapped_column(Float)  # length_unit**2 per unit thickness
    recovery: Mapped[float] = mapped_column(Float)  # over all sublevels
    dilution: Mapped[float] = mapped_column(Float)
    recovery_p05: Mapped[float | None] = mapped_column(Float)
    recovery_p95: Mapped[float | None] = mapped_column(Float)
    dilution_p05: Mapped[float | None] = mapped_column(Float)
    dilution_p95: Mapped[float | None] = mapped_column(Float)
    metal_recovery: Mapped[float | None] = mapped_column(Float)
    ore_left: Mapped[float] = mapped_column(Float)  # after the last sublevel
    balance_error: Mapped[float | None] = mapped_column(Float)  # largest over every increment
    dilution_limit: Mapped[float | None] = mapped_column(Float)  # of the search
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utc_now)


class StopeLevelRow(Base):
    """One sublevel of a stope: its drift, its draw and what it left."""

    __tablename__ = "stope_level_row"
    __table_args__ = (UniqueConstraint("stope_id", "sublevel"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    stope_id: Mapped[int] = mapped_column(ForeignKey("stope_result.id", ondelete="CASCADE"), index=True)
    sublevel: Mapped[int] = mapped_column(Integer)  # 1 = highest
    drawpoint_x: Mapped[float] = mapped_column(Float)
    drawpoint_z: Mapped[float] = mapped_column(Float)
    drift_offset: Mapped[float] = mapped_column(Float)  # from the footwall
    slice_ore: Mapped[float] = mapped_column(Float)
    drawn: Mapped[float] = mapped_column(Float)  # Q at the stop
    reached_cutoff: Mapped[bool] = mapped_column(Boolean)
    ore_drawn: Mapped[float] = mapped_column(Float)
    waste_drawn: Mapped[float] = mapped_column(Float)
    iez_area: Mapped[float | None] = mapped_column(Float)
    recovery: Mapped[float | None] = mapped_column(Float)
    dilution: Mapped[float | None] = mapped_column(Float)
    recovery_cum: Mapped[float] = mapped_column(Float)
    dilution_cum: Mapped[float] = mapped_column(Float)
    ore_left: Mapped[float] = mapped_column(Float)
    ore_left_footwall: Mapped[float] = mapped_column(Float)
    drawn_grade: Mapped[float | None] = mapped_column(Float)
    balance_error: Mapped[float | None] = mapped_column(Float)
    recovery_p05: Mapped[float | None] = mapped_column(Float)
    recovery_p50: Mapped[float | None] = mapped_column(Float)
    recovery_p95: Mapped[float | None] = mapped_column(Float)
    dilution_p05: Mapped[float | None] = mapped_column(Float)
    dilution_p50: Mapped[float | None] = mapped_column(Float)
    dilution_p95: Mapped[float | None] = mapped_column(Float)
    recovery_cum_p05: Mapped[float | None] = mapped_column(Float)
    recovery_cum_p95: Mapped[float | None] = mapped_column(Float)
    dilution_cum_p05: Mapped[float | None] = mapped_column(Float)
    dilution_cum_p95: Mapped[float | None] = mapped_column(Float)


class StopeCandidate(Base):
    """One layout of a stope's search, at the fitted parameters."""

    __tablename__ = "stope_candidate"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    stope_id: Mapped[int] = mapped_column(ForeignKey("stope_result.id", ondelete="CASCADE"), index=True)
    sublevel_interval: Mapped[float] = mapped_column(Float)
    drift_offset: Mapped[float] = mapped_column(Float)
    cutoff: Mapped[float] = mapped_column(Float)
    recovery: Mapped[float] = mapped_column(Float)
    dilution: Mapped[float] = mapped_column(Float)
    metal_recovery: Mapped[float | None] = mapped_column(Float)
    sublevels_reached: Mapped[int] = mapped_column(Integer)
    pareto: Mapped[bool] = mapped_column(Boolean)
    best: Mapped[bool] = mapped_column(Boolean)


# schema 0010: the public views of the stopes (docs/views.md)
STOPE_LEVEL_V1 = """
CREATE VIEW stope_level AS
SELECT
    s.dip_deg AS dip_deg,
    s.ore_width_m AS ore_width_m,
    s.label AS scheme,
    sr.layout_name AS layout,
    sr.layout_sha256 AS layout_sha256,
    sr.length_unit AS length_unit,
    sl.sublevel AS sublevel,
    sl.drawpoint_x AS drawpoint_x,
    sl.drawpoint_z AS drawpoint_z,
    sl.drift_offset AS drift_offset,
    sl.slice_ore AS slice_ore,
    sl.drawn AS drawn,
    sl.reached_cutoff AS reached_cutoff,
    sl.ore_drawn AS ore_drawn,
    sl.waste_drawn AS waste_drawn,
    sl.recovery AS recovery,
    sl.dilution AS dilution,
    sl.recovery_cum AS recovery_cum,
    sl.dilution_cum AS dilution_cum,
    sl.ore_left AS ore_left,
    sl.ore_left_footwall AS ore_left_footwall,
    sl.drawn_grade AS drawn_grade,
    sl.iez_area AS iez_area,
    sl.balance_error AS balance_error,
    sl.recovery_p05 AS recovery_p05,
    sl.recovery_p95 AS recovery_p95,
    sl.dilution_p05 AS dilution_p05,
    sl.dilution_p95 AS dilution_p95,
    sl.recovery_cum_p05 AS recovery_cum_p05,
    sl.recovery_cum_p95 AS recovery_cum_p95,
    sl.dilution_cum_p05 AS dilution_cum_p05,
    sl.dilution_cum_p95 AS dilution_cum_p95
FROM stope_level_row sl
JOIN stope_result sr ON sr.id = sl.stope_id
JOIN scheme s ON s.id = sr.scheme_id
"""

STOPE_SUMMARY_V1 = """
CREATE VIEW stope_summary AS
SELECT
    s.dip_deg AS dip_deg,
    s.ore_width_m AS ore_width_m,
    s.label AS scheme,
    sr.layout_name AS layout,
    sr.layout_sha256 AS layout_sha256,
    sr.length_unit AS length_unit,
    sr.scale AS scale,
    sr.searched AS searched,
    sr.sublevels AS sublevels,
    sr.sublevel_interval AS sublevel_interval,
    sr.cutoff AS cutoff,
    sr.ore_in_place AS ore_in_place,
    sr.recovery AS recovery,
    sr.dilution AS dilution,
    sr.recovery_p05 AS recovery_p05,
    sr.recovery_p95 AS recovery_p95,
    sr.dilution_p05 AS dilution_p05,
    sr.dilution_p95 AS dilution_p95,
    sr.metal_recovery AS metal_recovery,
    sr.ore_left AS ore_left,
    sr.balance_error AS balance_error,
    sr.status AS status,
    sr.message AS message
FROM stope_result sr
JOIN scheme s ON s.id = sr.scheme_id
"""

STOPE_SEARCH_V1 = """
CREATE VIEW stope_search AS
SELECT
    s.label AS scheme,
    sr.layout_name AS layout,
    sr.length_unit AS length_unit,
    sc.sublevel_interval AS sublevel_interval,
    sc.drift_offset AS drift_offset,
    sc.cutoff AS cutoff,
    sc.recovery AS recovery,
    sc.dilution AS dilution,
    sc.metal_recovery AS metal_recovery,
    sc.sublevels_reached AS sublevels_reached,
    sc.pareto AS pareto,
    sc.best AS best
FROM stope_candidate sc
JOIN stope_result sr ON sr.id = sc.stope_id
JOIN scheme s ON s.id = sr.scheme_id
"""

STOPE_VIEWS_V1 = (("stope_level", STOPE_LEVEL_V1), ("stope_summary", STOPE_SUMMARY_V1),
                  ("stope_search", STOPE_SEARCH_V1))
