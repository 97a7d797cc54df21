"""Predicted precision of planned layouts (``drawlab design``, docs/design.md).

One row per scheme, layout and parameter: the standard error the default fit is expected
to reach on that layout (``pipeline.model.design.information``). ``layout`` is ``as_tested``
for the scheme's stored tests, otherwise the layout file's name; re-running the command
replaces the rows of that scheme and layout. Standard errors are in the parameter's own
unit (lengths in ``length_unit``); ``step_mass_kg`` is the (mean) mass of one draw step.
"""

from __future__ import annotations

import datetime as dt

from sqlalchemy import DateTime, Float, ForeignKey, Integer, String, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from models.base import Base
from models.tables import utc_now


class DesignPredictionRow(Base):
    """One parameter's predicted standard error for one layout of one scheme."""

    __tablename__ = "design_prediction_row"
    __table_args__ = (UniqueConstraint("scheme_id", "layout", "parameter"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    scheme_id: Mapped[int] = mapped_column(ForeignKey("scheme.id", ondelete="CASCADE"), index=True)
    layout: Mapped[str] = mapped_column(String(100))  # as_tested, or the layout file's name
    parameter: Mapped[str] = mapped_column(String(16))
    predicted_se: Mapped[float | None] = mapped_column(Float)  # NULL: not identified on this layout
    predicted_rel_se: Mapped[float | None] = mapped_column(Float)  # predicted_se / the parameter's value
    n_markers: Mapped[int] = mapped_column(Integer)  # markers of one test (as tested: the mean)
    repetitions: Mapped[int] = mapped_column(Integer)
    step_mass_kg: Mapped[float | None] = mapped_column(Float)
    length_unit: Mapped[str] = mapped_column(String(8))  # unit of the length parameters' SEs
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utc_now)


# the public view (portable SQL), created and dropped in migration 0007
DESIGN_PREDICTION_V1 = """
CREATE VIEW design_prediction AS
SELECT
    s.dip_deg AS dip_deg,
    s.ore_width_m AS ore_width_m,
    s.label AS scheme,
    d.layout AS layout,
    d.parameter AS parameter,
    d.predicted_se AS predicted_se,
    d.predicted_rel_se AS predicted_rel_se,
    d.n_markers AS n_markers,
    d.repetitions AS repetitions,
    d.step_mass_kg AS step_mass,
    d.length_unit AS length_unit
FROM design_prediction_row d
JOIN scheme s ON s.id = d.scheme_id
"""

DESIGN_VIEWS_V1 = (("design_prediction", DESIGN_PREDICTION_V1),)
