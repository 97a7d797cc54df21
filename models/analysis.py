"""Tables of derived results: fits, IEZ boundary points and their agreement.

Every row belongs to a scheme and is replaced as a whole when its scheme is re-analysed
(``inputs_sha256`` says from which test contents it was made). Fitted parameters are in
``length_unit`` (``fit_result.length_unit``); positions in m. NaN is never stored: a
missing estimate is NULL.
"""

from __future__ import annotations

import datetime as dt

from sqlalchemy import Boolean, CheckConstraint, DateTime, Float, ForeignKey, Integer, String, Text, UniqueConstraint, false
from sqlalchemy import Select, select
from sqlalchemy.orm import Mapped, mapped_column

from models.base import Base
from models.tables import ID_MAX_LENGTH, utc_now

# ok: every check passed; suspect: estimates exist but a check failed (failed_checks says
# which); failed: no estimates. "boundary" is what fits before schema 0003 stored.
FIT_STATUSES = ("ok", "suspect", "boundary", "failed")
SUSPECT_KINDS = ("misread", "lost", "misfit")  # misfit: in a cluster the check ``residuals`` flagged
FITTED = ("alpha", "beta", "alpha1", "beta1", "f", "sigma")


class FitResult(Base):
    """One fit of the two-zone model: pooled over a scheme's tests, or of one repetition."""

    __tablename__ = "fit_result"
    __table_args__ = (
        CheckConstraint("status IN ('ok', 'suspect', 'boundary', 'failed')", name="status_valid"),
        CheckConstraint("z_l_source IN ('given', 'estimated')", name="z_l_source_valid"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    scheme_id: Mapped[int] = mapped_column(ForeignKey("scheme.id", ondelete="CASCADE"), index=True)
    test_pk: Mapped[int | None] = mapped_column(ForeignKey("test.id", ondelete="CASCADE"))  # NULL: pooled
    method: Mapped[str] = mapped_column(String(16))  # censored | paper
    is_default: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false())
    length_unit: Mapped[str] = mapped_column(String(8))  # unit of every length parameter below
    status: Mapped[str] = mapped_column(String(16))
    message: Mapped[str] = mapped_column(Text)
    n_tests: Mapped[int] = mapped_column(Integer)
    n_markers: Mapped[int] = mapped_column(Integer)
    n_drawn: Mapped[int] = mapped_column(Integer)
    z_l: Mapped[float | None] = mapped_column(Float)  # length_unit
    z_l_source: Mapped[str] = mapped_column(String(16))
    z_l_low: Mapped[float | None] = mapped_column(Float)  # 95 % profile bracket, length_unit
    z_l_high: Mapped[float | None] = mapped_column(Float)
    alpha: Mapped[float | None] = mapped_column(Float)
    alpha_se: Mapped[float | None] = mapped_column(Float)
    alpha_ci_low: Mapped[float | None] = mapped_column(Float)
    alpha_ci_high: Mapped[float | None] = mapped_column(Float)
    beta: Mapped[float | None] = mapped_column(Float)  # length_unit ** (2 - alpha)
    beta_se: Mapped[float | None] = mapped_column(Float)
    beta_ci_low: Mapped[float | None] = mapped_column(Float)
    beta_ci_high: Mapped[float | None] = mapped_column(Float)
    alpha1: Mapped[float | None] = mapped_column(Float)
    alpha1_se: Mapped[float | None] = mapped_column(Float)
    alpha1_ci_low: Mapped[float | None] = mapped_column(Float)
    alpha1_ci_high: Mapped[float | None] = mapped_column(Float)
    beta1: Mapped[float | None] = mapped_column(Float)  # length_unit ** (2 - alpha1)
    beta1_se: Mapped[float | None] = mapped_column(Float)
    beta1_ci_low: Mapped[float | None] = mapped_column(Float)
    beta1_ci_high: Mapped[float | None] = mapped_column(Float)
    f: Mapped[float | None] = mapped_column(Float)  # pure number
    f_se: Mapped[float | None] = mapped_column(Float)
    f_ci_low: Mapped[float | None] = mapped_column(Float)
    f_ci_high: Mapped[float | None] = mapped_column(Float)
    sigma: Mapped[float | None] = mapped_column(Float)  # scatter of ln discharge
    sigma_se: Mapped[float | None] = mapped_column(Float)
    sigma_ci_low: Mapped[float | None] = mapped_column(Float)
    sigma_ci_high: Mapped[float | None] = mapped_column(Float)
    # contamination of the records (robust fits only; NULL otherwise): the probability that a
    # drawn marker's recorded step is unrelated to its discharge, and that a drawn marker
    # was recorded as undrawn
    p_misread: Mapped[float | None] = mapped_column(Float)
    p_misread_se: Mapped[float | None] = mapped_column(Float)
    p_misread_ci_low: Mapped[float | None] = mapped_column(Float)
    p_misread_ci_high: Mapped[float | None] = mapped_column(Float)
    p_lost: Mapped[float | None] = mapped_column(Float)
    p_lost_se: Mapped[float | None] = mapped_column(Float)
    p_lost_ci_low: Mapped[float | None] = mapped_column(Float)
    p_lost_ci_high: Mapped[float | None] = mapped_column(Float)
    failed_checks: Mapped[str | None] = mapped_column(Text)  # comma-separated check names
    beyond_wall_share: Mapped[float | None] = mapped_column(Float)  # largest over the draw heights; NULL: walls unknown
    r_a: Mapped[float | None] = mapped_column(Float)  # correlation coefficient, zone A
    r_b: Mapped[float | None] = mapped_column(Float)  # correlation coefficient, zone B
    objective: Mapped[float | None] = mapped_column(Float)  # -ln L (censored) or SSE (paper)
    n_evaluations: Mapped[int] = mapped_column(Integer)
    seconds: Mapped[float] = mapped_column(Float)
    inputs_sha256: Mapped[str] = mapped_column(String(64))  # the tests' contents and settings
    code_version: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utc_now)


class AnalysedTest(Base):
    """A test, and its content, that a scheme's stored results were made from.

    Written with the results (``pipeline.store.analysis``); the views ``scheme_fit`` and
    ``scheme_fit_all`` call a scheme stale when its tests differ from these: a test added,
    replaced or gone. ``test_id`` is the lab's id, with no foreign key, so that a test gone
    from the database is still seen.
    """

    __tablename__ = "analysed_test"
    __table_args__ = (UniqueConstraint("scheme_id", "test_id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    scheme_id: Mapped[int] = mapped_column(ForeignKey("scheme.id", ondelete="CASCADE"), index=True)
    test_id: Mapped[str] = mapped_column(String(ID_MAX_LENGTH))
    content_sha256: Mapped[str] = mapped_column(String(64))


def default_fit_of(scheme_id: int) -> Select:
    """SELECT of a scheme's default pooled fit (what the view ``scheme_fit`` shows of it)."""
    return select(FitResult).where(FitResult.scheme_id == scheme_id, FitResult.test_pk.is_(None),
                                   FitResult.is_default.is_(True))


class IEZBoundaryPoint(Base):
    """A left/right pair of the IEZ boundary on one level for one draw height (m)."""

    __tablename__ = "iez_boundary_point"
    __table_args__ = (
        CheckConstraint("source IN ('experimental', 'theoretical')", name="source_valid"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    scheme_id: Mapped[int] = mapped_column(ForeignKey("scheme.id", ondelete="CASCADE"), index=True)
    test_pk: Mapped[int | None] = mapped_column(ForeignKey("test.id", ondelete="CASCADE"))  # NULL: pooled
    source: Mapped[str] = mapped_column(String(16))
    method: Mapped[str | None] = mapped_column(String(16))  # the fit behind a theoretical point
    height_m: Mapped[float] = mapped_column(Float)  # draw height
    z_m: Mapped[float] = mapped_column(Float)  # level
    x_left_m: Mapped[float] = mapped_column(Float)
    x_right_m: Mapped[float] = mapped_column(Float)
    q_f_m2: Mapped[float | None] = mapped_column(Float)  # drawn amount when the apex was drawn


class IEZComparison(Base):
    """Experimental (pooled) against theoretical IEZ for one scheme, method and draw height."""

    __tablename__ = "iez_comparison"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    scheme_id: Mapped[int] = mapped_column(ForeignKey("scheme.id", ondelete="CASCADE"), index=True)
    method: Mapped[str] = mapped_column(String(16))
    height_m: Mapped[float] = mapped_column(Float)
    n_levels: Mapped[int] = mapped_column(Integer)
    mean_distance_m: Mapped[float | None] = mapped_column(Float)
    max_distance_m: Mapped[float | None] = mapped_column(Float)
    overlap: Mapped[float | None] = mapped_column(Float)  # intersection / union of the areas
    beyond_wall_share: Mapped[float | None] = mapped_column(Float)  # of the fit's IEZ area; NULL: walls unknown


class SuspectMarker(Base):
    """A marker a robust fit believes misread (wrong step) or lost (drawn, recorded undrawn), or
    one of a cluster of such markers that the check ``residuals`` finds is the model's misfit."""

    __tablename__ = "suspect_marker_row"  # the view ``suspect_marker`` shows it with names
    __table_args__ = (
        CheckConstraint("kind IN ('misread', 'lost', 'misfit')", name="kind_valid"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    fit_id: Mapped[int] = mapped_column(ForeignKey("fit_result.id", ondelete="CASCADE"), index=True)
    test_pk: Mapped[int] = mapped_column(ForeignKey("test.id", ondelete="CASCADE"), index=True)
    marker_id: Mapped[str] = mapped_column(String(100))
    kind: Mapped[str] = mapped_column(String(16))
    recorded_step: Mapped[int | None] = mapped_column(Integer)  # NULL: recorded as undrawn
    expected_step_low: Mapped[int | None] = mapped_column(Integer)  # steps the model expects it in
    expected_step_high: Mapped[int | None] = mapped_column(Integer)  # NULL: beyond the last step
    probability: Mapped[float] = mapped_column(Float)  # posterior probability of ``kind``


class LawFitRow(Base):
    """One flow law fitted to a scheme's pooled markers, and its place in the comparison.

    ``parameters`` is JSON text: {name: {"estimate": value, "se": value}} in ``length_unit``
    (null where unknown). The comparison is ``pipeline.analysis.comparison`` (docs/laws.md).
    """

    __tablename__ = "law_fit"
    __table_args__ = (
        CheckConstraint("status IN ('ok', 'suspect', 'boundary', 'failed')", name="status_valid"),
        UniqueConstraint("scheme_id", "model"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    scheme_id: Mapped[int] = mapped_column(ForeignKey("scheme.id", ondelete="CASCADE"), index=True)
    model: Mapped[str] = mapped_column(String(16))  # two_zone | one_zone | kinematic | ellipse
    length_unit: Mapped[str] = mapped_column(String(8))
    n_parameters: Mapped[int] = mapped_column(Integer)  # everything fitted, sigma and contamination included
    n_observations: Mapped[int] = mapped_column(Integer)  # markers
    loglik: Mapped[float | None] = mapped_column(Float)
    aic: Mapped[float | None] = mapped_column(Float)
    bic: Mapped[float | None] = mapped_column(Float)
    delta_aic: Mapped[float | None] = mapped_column(Float)
    akaike_weight: Mapped[float] = mapped_column(Float)  # 0 for a failed fit
    preferred: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false())
    indistinct_from: Mapped[str | None] = mapped_column(String(16))  # the law the data cannot tell it from
    lrt_against: Mapped[str | None] = mapped_column(String(16))  # the law this one is nested in
    lrt_p_value: Mapped[float | None] = mapped_column(Float)
    status: Mapped[str] = mapped_column(String(16))
    message: Mapped[str] = mapped_column(Text)
    parameters: Mapped[str] = mapped_column(Text)  # JSON
    inputs_sha256: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utc_now)
