"""The layout as tested and the stored default fit of a scheme; storing predictions.

Takes a session and never commits. Positions and draw schedules come from
``pipeline.store.analysis.load_scheme``, as the fits see them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from models import DrawStep, Scheme, Test
from models.analysis import default_fit_of
from models.design import DesignPredictionRow
from pipeline.model.design.information import CONTAMINATION, LOG_PARAMETERS, ModelPoint, Precision, TestPlan
from pipeline.model.design.proposals import AsTested, DesignInputError
from pipeline.model.theory import TwoZoneParams


def design_figure_path(out: Path | str, label: str) -> Path:
    """``OUT/design/design_D55-W40.png``: each layout's markers over the fitted IEZ."""
    return Path(out) / "design" / f"design_{label}.png"


@dataclass(frozen=True)
class StoredFit:
    point: ModelPoint
    se: dict  # the stored standard errors
    status: str
    z_l_source: str


def find_scheme(session: Session, label: str) -> Scheme:
    scheme = session.scalar(select(Scheme).where(Scheme.label == label))
    if scheme is None:
        known = session.scalars(select(Scheme.label).order_by(Scheme.label)).all()
        raise DesignInputError(f"--scheme: no scheme {label!r} stored (known: {', '.join(known) or 'none'})")
    return scheme


def stored_fit(session: Session, scheme: Scheme) -> StoredFit | None:
    """The scheme's default pooled fit as a model point, or None when there is none usable."""
    row = session.scalars(default_fit_of(scheme.id)).first()
    if row is None or row.status == "failed" or row.alpha is None or row.z_l is None:
        return None
    params = TwoZoneParams(row.alpha, row.beta, row.alpha1, row.beta1, row.f, row.z_l, scheme.dip_deg)
    point = ModelPoint(params, row.sigma, row.p_misread or 0.0, row.p_lost or 0.0, row.length_unit)
    se = {k: getattr(row, f"{k}_se") for k in (*LOG_PARAMETERS, *CONTAMINATION)}
    return StoredFit(point, {k: (math.nan if v is None else float(v)) for k, v in se.items()}, row.status,
                     row.z_l_source)


def load_as_tested(session: Session, scheme: Scheme, unit: str) -> AsTested:
    """One plan per stored test of ``scheme`` (lengths in ``unit``)."""
    from pipeline.store.analysis import load_scheme

    data = load_scheme(session, scheme.id, unit)
    if not data.tests:
        raise DesignInputError(f"--scheme: scheme {scheme.label} has no stored tests")
    obs = data.observations
    plans = tuple(TestPlan(obs.x[obs.test_index == i], obs.z[obs.test_index == i], obs.ln_cum[i], 1)
                  for i in range(len(data.tests)))
    pks = [t.pk for t in data.tests]
    masses = session.scalars(select(DrawStep.mass_kg).where(DrawStep.test_pk.in_(pks))).all()
    totals = session.execute(select(DrawStep.test_pk, DrawStep.cumulative_mass_kg)
                             .where(DrawStep.test_pk.in_(pks))).all()
    last: dict[int, float] = {}
    for pk, cum in totals:
        last[pk] = max(last.get(pk, 0.0), cum)
    props = session.execute(select(Test.bulk_density_kg_m3, Test.model_thickness_m).where(Test.id.in_(pks))).all()
    return AsTested(scheme.id, scheme.label, scheme.dip_deg, scheme.ore_width_m, plans,
                    float(np.mean(masses)) if masses else math.nan,
                    float(np.mean(list(last.values()))) if last else math.nan,
                    float(np.mean([p[0] for p in props])), float(np.mean([p[1] for p in props])),
                    int(round(np.mean([p.x.size for p in plans]))))


def store_prediction(session: Session, scheme_id: int, layout: str, prediction: Precision, *, n_markers: int,
                     repetitions: int, step_mass_kg: float | None, unit: str) -> None:
    """Replace the rows of ``scheme_id`` and ``layout`` with ``prediction`` (no commit)."""
    session.execute(delete(DesignPredictionRow).where(DesignPredictionRow.scheme_id == scheme_id,
                                                      DesignPredictionRow.layout == layout))

    def clean(v):
        return float(v) if v is not None and math.isfinite(v) else None

    for name in prediction.names:
        session.add(DesignPredictionRow(
            scheme_id=scheme_id, layout=layout, parameter=name, predicted_se=clean(prediction.se[name]),
            predicted_rel_se=clean(prediction.rel_se[name]), n_markers=int(n_markers),
            repetitions=int(repetitions), step_mass_kg=clean(step_mass_kg), length_unit=unit))
    session.flush()
