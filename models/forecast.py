"""Tables of recovery and dilution forecasts (``pipeline.model.forecast``, docs/forecast.md).

One ``forecast_result`` per scheme and geometry name (re-running replaces it with its
points), made from the scheme's default pooled fit: a refit deletes the fit row and, by
the foreign key, its forecasts, which are then stale. Drawn quantities and areas are in
``length_unit`` squared per unit thickness (the fit's unit); masses in kg. NaN is never
stored: a missing figure is NULL.
"""

from __future__ import annotations

import datetime as dt

from sqlalchemy import CheckConstraint, DateTime, Float, ForeignKey, Integer, String, Text, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from models.base import Base
from models.tables import utc_now


class ForecastResult(Base):
    """A scheme's forecast on one ore geometry: its settings and summary figures."""

    __tablename__ = "forecast_result"
    __table_args__ = (
        CheckConstraint("status IN ('ok', 'suspect', 'failed')", name="status_valid"),
        UniqueConstraint("scheme_id", "geometry_name"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    scheme_id: Mapped[int] = mapped_column(ForeignKey("scheme.id", ondelete="CASCADE"), index=True)
    fit_id: Mapped[int] = mapped_column(ForeignKey("fit_result.id", ondelete="CASCADE"), index=True)
    geometry_name: Mapped[str] = mapped_column(String(100))
    geometry_sha256: Mapped[str] = mapped_column(String(64))
    length_unit: Mapped[str] = mapped_column(String(8))  # the fit's unit
    status: Mapped[str] = mapped_column(String(16))  # ok | suspect (see message)
    message: Mapped[str] = mapped_column(Text)
    # the geometry's plausibility warnings (pipeline.model.forecast.plausibility), "; "-joined;
    # NULL: none. A forecast with warnings is suspect.
    warnings: Mapped[str | None] = mapped_column(Text)
    ore_area: Mapped[float] = mapped_column(Float)  # length_unit**2
    kg_per_drawn: Mapped[float] = mapped_column(Float)  # kg per length_unit**2 drawn (density x thickness)
    draws: Mapped[int] = mapped_column(Integer)
    samples: Mapped[int] = mapped_column(Integer)  # parameter samples behind the bands (0: none)
    seed: Mapped[int] = mapped_column(Integer)
    covariance: Mapped[str] = mapped_column(Text)  # how the sampling covariance was built
    cutoff: Mapped[float] = mapped_column(Float)  # waste fraction at which drawing stops
    ore_grade: Mapped[float | None] = mapped_column(Float)
    waste_grade: Mapped[float | None] = mapped_column(Float)
    dilution_entry_drawn: Mapped[float] = mapped_column(Float)  # smallest Q0 over the waste
    dilution_entry_x: Mapped[float] = mapped_column(Float)  # where, length_unit
    dilution_entry_z: Mapped[float] = mapped_column(Float)
    stop_drawn: Mapped[float | None] = mapped_column(Float)  # NULL: the cutoff is not reached
    recovery_at_stop: Mapped[float | None] = mapped_column(Float)
    dilution_at_stop: Mapped[float | None] = mapped_column(Float)
    drawn_grade_at_stop: Mapped[float | None] = mapped_column(Float)
    metal_recovery_at_stop: Mapped[float | None] = mapped_column(Float)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utc_now)


class ForecastPoint(Base):
    """One point of a forecast's curves: a drawn quantity and what the IEZ holds then."""

    __tablename__ = "forecast_point"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    forecast_id: Mapped[int] = mapped_column(ForeignKey("forecast_result.id", ondelete="CASCADE"), index=True)
    point: Mapped[int] = mapped_column(Integer)  # 0, 1, ... in order of drawn
    drawn: Mapped[float] = mapped_column(Float)  # Q, length_unit**2 per unit thickness
    drawn_mass_kg: Mapped[float] = mapped_column(Float)
    recovery: Mapped[float] = mapped_column(Float)
    dilution: Mapped[float] = mapped_column(Float)
    waste_fraction: Mapped[float] = mapped_column(Float)
    iez_area: Mapped[float] = mapped_column(Float)  # length_unit**2
    recovery_p05: Mapped[float | None] = mapped_column(Float)
    recovery_p50: Mapped[float | None] = mapped_column(Float)
    recovery_p95: Mapped[float | None] = mapped_column(Float)
    dilution_p05: Mapped[float | None] = mapped_column(Float)
    dilution_p50: Mapped[float | None] = mapped_column(Float)
    dilution_p95: Mapped[float | None] = mapped_column(Float)
    drawn_grade: Mapped[float | None] = mapped_column(Float)


# schema 0006: the public views of the forecasts (docs/views.md)
FORECAST_CURVE_V1 = """
CREATE VIEW forecast_curve AS
SELECT
    s.dip_deg AS dip_deg,
    s.ore_width_m AS ore_width_m,
    s.label AS scheme,
    fr.geometry_name AS geometry,
    fr.geometry_sha256 AS geometry_sha256,
    fp.drawn AS drawn,
    fp.drawn_mass_kg AS drawn_mass_kg,
    fr.length_unit AS length_unit,
    fp.recovery AS recovery,
    fp.dilution AS dilution,
    fp.waste_fraction AS waste_fraction,
    fp.iez_area AS iez_area,
    fp.recovery_p05 AS recovery_p05,
    fp.recovery_p95 AS recovery_p95,
    fp.dilution_p05 AS dilution_p05,
    fp.dilution_p95 AS dilution_p95
FROM forecast_point fp
JOIN forecast_result fr ON fr.id = fp.forecast_id
JOIN scheme s ON s.id = fr.scheme_id
"""

FORECAST_SUMMARY_V1 = """
CREATE VIEW forecast_summary AS
SELECT
    s.dip_deg AS dip_deg,
    s.ore_width_m AS ore_width_m,
    s.label AS scheme,
    fr.geometry_name AS geometry,
    fr.geometry_sha256 AS geometry_sha256,
    fr.length_unit AS length_unit,
    fr.dilution_entry_drawn AS dilution_entry_drawn,
    fr.stop_drawn AS stop_drawn,
    fr.recovery_at_stop AS recovery_at_stop,
    fr.dilution_at_stop AS dilution_at_stop,
    fr.drawn_grade_at_stop AS drawn_grade_at_stop,
    fr.metal_recovery_at_stop AS metal_recovery_at_stop,
    fr.status AS status,
    fr.message AS message
FROM forecast_result fr
JOIN scheme s ON s.id = fr.scheme_id
"""

FORECAST_VIEWS_V1 = (("forecast_curve", FORECAST_CURVE_V1), ("forecast_summary", FORECAST_SUMMARY_V1))

# V2 (schema 0011): the geometry's plausibility warnings (NULL: none), after the message.
FORECAST_SUMMARY_V2 = FORECAST_SUMMARY_V1.replace(
    "    fr.message AS message\n", "    fr.message AS message,\n    fr.warnings AS warnings\n", 1)
assert FORECAST_SUMMARY_V2 != FORECAST_SUMMARY_V1

SUMMARY_VIEWS_V1 = (("forecast_summary", FORECAST_SUMMARY_V1),)
SUMMARY_VIEWS_V2 = (("forecast_summary", FORECAST_SUMMARY_V2),)
