"""Tables and views of the held-out check (``pipeline.analysis.heldout``, docs/views.md).

``heldout_check``: per scheme and model (two_zone, and the preferred law when it is
another), the leave-one-repetition-out check: coverage of the 90 % predictive interval,
mean log predictive probability, the KS test of the PITs. ``marker_residual_row``: per
marker, the randomized quantile residual of the pooled default fit, and the held-out one.
Rows belong to a scheme and are replaced with its other results (``pipeline.store.analysis``).
"""

from __future__ import annotations

import datetime as dt

from sqlalchemy import CheckConstraint, DateTime, Float, ForeignKey, Integer, String, Text, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from models.base import Base
from models.tables import utc_now


class HeldoutCheck(Base):
    """One model's leave-one-repetition-out check on one scheme."""

    __tablename__ = "heldout_check"
    __table_args__ = (
        CheckConstraint("status IN ('ok', 'suspect', 'failed')", name="status_valid"),
        UniqueConstraint("scheme_id", "model"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    scheme_id: Mapped[int] = mapped_column(ForeignKey("scheme.id", ondelete="CASCADE"), index=True)
    model: Mapped[str] = mapped_column(String(16))  # two_zone | one_zone | kinematic | ellipse
    n_folds: Mapped[int] = mapped_column(Integer)  # repetitions left out whose fold could be fitted
    n_markers: Mapped[int] = mapped_column(Integer)  # held-out markers predicted
    heldout_coverage_90: Mapped[float | None] = mapped_column(Float)  # share of PITs in [0.05, 0.95]
    heldout_log_score: Mapped[float | None] = mapped_column(Float)  # mean ln predictive probability
    ks_statistic: Mapped[float | None] = mapped_column(Float)  # PITs against U(0, 1)
    ks_p_value: Mapped[float | None] = mapped_column(Float)
    status: Mapped[str] = mapped_column(String(16))
    message: Mapped[str] = mapped_column(Text)
    seconds: Mapped[float] = mapped_column(Float)
    inputs_sha256: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utc_now)


class MarkerResidual(Base):
    """A marker's randomized PIT and quantile residual under the scheme's default two-zone fit."""

    __tablename__ = "marker_residual_row"  # the view ``marker_residual`` shows it with names

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    scheme_id: Mapped[int] = mapped_column(ForeignKey("scheme.id", ondelete="CASCADE"), index=True)
    test_pk: Mapped[int] = mapped_column(ForeignKey("test.id", ondelete="CASCADE"), index=True)
    marker_id: Mapped[str] = mapped_column(String(100))
    pit: Mapped[float | None] = mapped_column(Float)  # pooled fit
    residual: Mapped[float | None] = mapped_column(Float)  # Phi^-1(pit)
    heldout_pit: Mapped[float | None] = mapped_column(Float)  # the fold that left the marker's test out
    heldout_residual: Mapped[float | None] = mapped_column(Float)


SCHEME_VALIDATION_V1 = """
CREATE VIEW scheme_validation AS
SELECT
    s.dip_deg AS dip_deg,
    s.ore_width_m AS ore_width_m,
    s.label AS scheme,
    hc.model AS model,
    hc.n_folds AS n_folds,
    hc.n_markers AS n_markers,
    hc.heldout_coverage_90 AS heldout_coverage_90,
    hc.heldout_log_score AS heldout_log_score,
    hc.ks_statistic AS ks_statistic,
    hc.ks_p_value AS ks_p_value,
    hc.status AS status,
    hc.message AS message
FROM heldout_check hc
JOIN scheme s ON s.id = hc.scheme_id
"""

MARKER_RESIDUAL_V1 = """
CREATE VIEW marker_residual AS
SELECT
    s.dip_deg AS dip_deg,
    s.ore_width_m AS ore_width_m,
    s.label AS scheme,
    t.test_id AS test_id,
    t.repetition AS repetition,
    mr.marker_id AS marker_id,
    m.x0_m AS x0_m,
    m.z0_m AS z0_m,
    m.step AS step,
    mr.pit AS pit,
    mr.residual AS residual,
    mr.heldout_pit AS heldout_pit,
    mr.heldout_residual AS heldout_residual
FROM marker_residual_row mr
JOIN scheme s ON s.id = mr.scheme_id
JOIN test t ON t.id = mr.test_pk
LEFT JOIN marker m ON m.test_pk = mr.test_pk AND m.marker_id = mr.marker_id
"""

VALIDATION_VIEWS_V1 = (("scheme_validation", SCHEME_VALIDATION_V1), ("marker_residual", MARKER_RESIDUAL_V1))
