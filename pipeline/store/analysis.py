"""A scheme's analysis and the database: its observations in, its results out.

``load_scheme`` reads a scheme's tests and markers (through the view ``marker_discharge``)
into ``pipeline.analysis.scheme.SchemeData``; ``store_analysis`` replaces its derived rows
with a ``SchemeAnalysis``; both take a session and never commit. ``analyse_one`` runs one
scheme whose inputs changed (read and compute holding no write lock, then store in a short
transaction of its own); ``analyse_database`` does every scheme. Positions are stored in
m; parameters in the fit's length unit.

A refit removes what was made from the old fit: the scheme's forecasts and stopes (by the
foreign key on their fit row) and its design predictions. ``store_analysis`` says which
(``Replaced``); ``analyse_one`` given the output folder removes their files under it in
the same step as the commit (``pipeline.core.stopping.finishing``), so rows and files agree.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sqlalchemy import Engine, delete, select, update
from sqlalchemy.orm import Session

from models import MARKER_DISCHARGE, DrawStep, Marker, Scheme, Test
from models.analysis import FitResult as FitRow
from models.analysis import AnalysedTest, IEZBoundaryPoint, IEZComparison, LawFitRow, SuspectMarker
from models.design import DesignPredictionRow
from models.forecast import ForecastResult
from models.stope import StopeResult
from models.validation import HeldoutCheck, MarkerResidual
from pipeline.analysis.comparison import LawFit
from pipeline.analysis.heldout import SchemeValidation
from pipeline.analysis.scheme import SchemeAnalysis, SchemeData, TestInfo, analyse_scheme, inputs_sha256
from pipeline.core.names import scheme_label
from pipeline.core.provenance import code_version
from pipeline.core.units import LENGTH_UNITS_M, discharge_m2
from pipeline.model.fits import DEFAULT_METHOD, FitResult, MarkerObservations
from pipeline.model.fits.result import CONTAMINATION


def scheme_tests(session: Session, scheme_id: int) -> tuple[TestInfo, ...]:
    """The scheme's tests (no markers): enough to tell whether its inputs changed."""
    tests = session.execute(
        select(Test.id, Test.test_id, Test.repetition, Test.content_sha256, Test.z_demarcation_m,
               Test.footwall_x0_m, Test.hanging_wall_x0_m)
        .where(Test.scheme_id == scheme_id).order_by(Test.repetition, Test.test_id)
    ).all()
    return tuple(TestInfo(*row) for row in tests)


def load_scheme(session: Session, scheme_id: int, unit: str = "dm") -> SchemeData:
    """A scheme's tests and their markers' discharge intervals (from ``marker_discharge``)."""
    scheme = session.get(Scheme, scheme_id)
    infos = scheme_tests(session, scheme_id)
    index = {t.test_id: i for i, t in enumerate(infos)}
    md = MARKER_DISCHARGE.c
    rows = session.execute(
        select(md.test_id, md.x0_m, md.z0_m, md.q_lo_m2, md.q_hi_m2, md.marker_id, md.step)
        .where(md.test_id.in_(list(index))).order_by(md.test_id, md.marker_id)
    ).all()
    cols = list(zip(*rows)) if rows else [[]] * 7
    q_hi = np.array([np.nan if v is None else v for v in cols[4]], float)
    obs = MarkerObservations.from_si(
        np.array(cols[1], float), np.array(cols[2], float), np.array(cols[3], float), q_hi,
        np.array([index[t] for t in cols[0]], int), scheme.dip_deg, unit,
        step=np.array([0 if v is None else v for v in cols[6]], int), cum_m2=draw_schedules_m2(session, infos),
        marker_id=np.array(cols[5], object),
    )
    return SchemeData(scheme.id, scheme.dip_deg, scheme.ore_width_m, infos, obs)


def draw_schedules_m2(session: Session, tests: tuple[TestInfo, ...]) -> list[np.ndarray]:
    """Per test (in ``tests`` order): the cumulative discharge after each step [m**2]."""
    pks = [t.pk for t in tests]
    constants = {pk: (rho, t) for pk, rho, t in session.execute(
        select(Test.id, Test.bulk_density_kg_m3, Test.model_thickness_m).where(Test.id.in_(pks)))}
    cum: dict[int, list[float]] = {pk: [] for pk in pks}
    for pk, mass in session.execute(select(DrawStep.test_pk, DrawStep.cumulative_mass_kg)
                                    .where(DrawStep.test_pk.in_(pks)).order_by(DrawStep.test_pk, DrawStep.step)):
        cum[pk].append(discharge_m2(mass, *constants[pk]))
    return [np.array(cum[pk], float) for pk in pks]


def _none_if_nan(value):
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _fit_row(data: SchemeData, index: int | None, fit: FitResult, unit: str, inputs: str) -> dict:
    row = dict(
        scheme_id=data.scheme_id, test_pk=None if index is None else data.tests[index].pk,
        method=fit.method, is_default=index is None and fit.method == DEFAULT_METHOD,
        length_unit=unit, status=fit.status, message=fit.message or "",
        n_tests=fit.n_tests, n_markers=fit.n_markers, n_drawn=fit.n_drawn,
        z_l=_none_if_nan(fit.z_l), z_l_source=fit.z_l_source,
        z_l_low=_none_if_nan(fit.z_l_low), z_l_high=_none_if_nan(fit.z_l_high),
        r_a=_none_if_nan(fit.r_a), r_b=_none_if_nan(fit.r_b), objective=_none_if_nan(fit.objective),
        n_evaluations=fit.n_evaluations, seconds=fit.seconds, inputs_sha256=inputs, code_version=code_version(),
    )
    row["failed_checks"] = ",".join(fit.checks_failed) or None
    row["beyond_wall_share"] = _none_if_nan(fit.beyond_wall_share)
    for name in ("alpha", "beta", "alpha1", "beta1", "f", "sigma", *CONTAMINATION):
        row[name] = _none_if_nan(fit.estimate.get(name))
        row[f"{name}_se"] = _none_if_nan(fit.se.get(name))
        row[f"{name}_ci_low"] = _none_if_nan(fit.ci_low.get(name))
        row[f"{name}_ci_high"] = _none_if_nan(fit.ci_high.get(name))
    return row


def _law_row(data: SchemeData, lf: LawFit, unit: str, inputs: str) -> dict:
    return dict(
        scheme_id=data.scheme_id, model=lf.model, length_unit=unit, n_parameters=lf.n_parameters,
        n_observations=lf.n_observations, loglik=_none_if_nan(lf.loglik), aic=_none_if_nan(lf.aic),
        bic=_none_if_nan(lf.bic), delta_aic=_none_if_nan(lf.delta_aic), akaike_weight=float(lf.akaike_weight),
        preferred=bool(lf.preferred), indistinct_from=lf.indistinct_from, lrt_against=lf.lrt_against,
        lrt_p_value=_none_if_nan(lf.lrt_p_value),
        status=lf.status, message=lf.message or "", parameters=json.dumps(lf.parameters(), sort_keys=True),
        inputs_sha256=inputs,
    )


def _validation_rows(data: SchemeData, v: SchemeValidation, inputs: str) -> tuple[list[dict], list[dict]]:
    checks = [dict(scheme_id=data.scheme_id, model=c.model, n_folds=c.n_folds, n_markers=c.n_markers,
                   heldout_coverage_90=_none_if_nan(c.coverage_90), heldout_log_score=_none_if_nan(c.log_score),
                   ks_statistic=_none_if_nan(c.ks_statistic), ks_p_value=_none_if_nan(c.ks_p_value),
                   status=c.status, message=c.message, seconds=c.seconds, inputs_sha256=inputs) for c in v.checks]
    markers = []
    if v.pit is not None:
        obs = data.observations
        nan = np.full(obs.x.size, np.nan)
        held_pit = v.heldout_pit if v.heldout_pit is not None else nan
        held_res = v.heldout_residual if v.heldout_residual is not None else nan
        pks = [t.pk for t in data.tests]
        markers = [dict(scheme_id=data.scheme_id, test_pk=pks[int(t)], marker_id=str(m), pit=_none_if_nan(p),
                        residual=_none_if_nan(r), heldout_pit=_none_if_nan(hp), heldout_residual=_none_if_nan(hr))
                   for t, m, p, r, hp, hr in zip(obs.test_index, obs.marker_id, v.pit, v.residual, held_pit, held_res)]
    return checks, markers


@dataclass(frozen=True)
class Replaced:
    """What a refit removed with the scheme's old fit, by name: forecasts (geometry),
    stopes and design predictions (layout)."""

    forecasts: tuple[str, ...] = ()
    stopes: tuple[str, ...] = ()
    designs: tuple[str, ...] = ()

    def __bool__(self) -> bool:
        return bool(self.forecasts or self.stopes or self.designs)

    def files(self, out: Path, label: str) -> list[Path]:
        """Their files under ``out`` (as ``drawlab forecast``, ``stope`` and ``design`` name them)."""
        from pipeline.store.design import design_figure_path
        from pipeline.store.forecasts import forecast_path
        from pipeline.store.stope import stope_figure_paths, stope_path

        paths = [forecast_path(out, label, name) for name in self.forecasts]
        for name in self.stopes:
            paths += [stope_path(out, label, name), *stope_figure_paths(out, label, name)]
        if self.designs:
            paths.append(design_figure_path(out, label))
        return paths

    def describe(self) -> str:
        """``forecast default, stope S1, design predictions (as_tested)``."""
        parts = [f"forecast {name}" for name in self.forecasts] + [f"stope {name}" for name in self.stopes]
        if self.designs:
            parts.append(f"design predictions ({', '.join(self.designs)})")
        return ", ".join(parts)


def _made_from_old_fit(session: Session, scheme_id: int) -> Replaced:
    def names(column, where):
        return tuple(session.execute(select(column).where(where).distinct().order_by(column)).scalars())

    return Replaced(names(ForecastResult.geometry_name, ForecastResult.scheme_id == scheme_id),
                    names(StopeResult.layout_name, StopeResult.scheme_id == scheme_id),
                    names(DesignPredictionRow.layout, DesignPredictionRow.scheme_id == scheme_id))


def store_analysis(session: Session, data: SchemeData, result: SchemeAnalysis, unit: str,
                   laws: tuple[str, ...] | None = None) -> Replaced:
    """Replace the scheme's derived rows with ``result`` (no commit); ``laws`` as analysed
    (None: all), for the inputs key. Returns what went with the old fit (``Replaced``).

    The suspect markers of every pooled fit that has them (``robust``) go to ``suspect_marker_row``.
    """
    replaced = _made_from_old_fit(session, data.scheme_id)
    session.execute(delete(SuspectMarker).where(SuspectMarker.fit_id.in_(
        select(FitRow.id).where(FitRow.scheme_id == data.scheme_id))))
    # design predictions too: they were made from the old fit and tests (forecasts go with their fit row)
    for table in (FitRow, IEZBoundaryPoint, IEZComparison, LawFitRow, HeldoutCheck, MarkerResidual,
                  DesignPredictionRow, AnalysedTest):
        session.execute(delete(table).where(table.scheme_id == data.scheme_id))
    # the tests the results are made from: a scheme whose tests differ is stale (views scheme_fit*)
    if data.tests:
        session.execute(AnalysedTest.__table__.insert(), [dict(scheme_id=data.scheme_id, test_id=t.test_id,
                                                               content_sha256=t.content_sha256) for t in data.tests])
    inputs = data.inputs_sha256(unit, laws)
    if result.laws:
        session.execute(LawFitRow.__table__.insert(), [_law_row(data, lf, unit, inputs) for lf in result.laws])
    if result.validation is not None:
        checks, markers = _validation_rows(data, result.validation, inputs)
        if checks:
            session.execute(HeldoutCheck.__table__.insert(), checks)
        if markers:
            session.execute(MarkerResidual.__table__.insert(), markers)
    suspects = []
    for i, f in result.fits:
        row = _fit_row(data, i, f, unit, inputs)
        if i is not None or not f.suspects:
            session.execute(FitRow.__table__.insert(), [row])
            continue
        fit_id = session.execute(FitRow.__table__.insert().returning(FitRow.id), [row]).scalar_one()
        suspects += [dict(fit_id=fit_id, test_pk=data.tests[s.test_index].pk, marker_id=s.marker_id, kind=s.kind,
                          recorded_step=s.recorded_step or None, expected_step_low=s.expected_low or None,
                          expected_step_high=s.expected_high or None, probability=float(s.probability))
                     for s in f.suspects]
    if suspects:
        session.execute(SuspectMarker.__table__.insert(), suspects)
    m = LENGTH_UNITS_M[unit]
    points = []
    for s in result.iez:
        pk = None if s.test_index is None else data.tests[s.test_index].pk
        for h, z, xl, xr, lq in zip(s.height, s.z, s.x_left, s.x_right, s.ln_q_f):
            points.append(dict(scheme_id=data.scheme_id, test_pk=pk, source=s.source, method=s.method,
                               height_m=float(h * m), z_m=float(z * m),  # plain floats, not numpy
                               x_left_m=float(xl * m), x_right_m=float(xr * m),
                               q_f_m2=_none_if_nan(np.exp(lq) * m * m)))
    if points:
        session.execute(IEZBoundaryPoint.__table__.insert(), points)
    comparisons = [dict(scheme_id=data.scheme_id, method=method, height_m=float(a.height * m), n_levels=a.n_levels,
                        mean_distance_m=_none_if_nan(a.mean_distance * m),
                        max_distance_m=_none_if_nan(a.max_distance * m), overlap=_none_if_nan(a.overlap),
                        beyond_wall_share=_none_if_nan(result.wall_shares.get((method, float(a.height)))))
                   for method, a in result.agreement]
    if comparisons:
        session.execute(IEZComparison.__table__.insert(), comparisons)
    session.execute(update(Test).where(Test.scheme_id == data.scheme_id).values(stale=False))
    return replaced


def stored_inputs_sha256(session: Session, scheme_id: int) -> str | None:
    """The inputs hash the scheme's stored results were made from (None: nothing stored)."""
    return session.execute(
        select(FitRow.inputs_sha256).where(FitRow.scheme_id == scheme_id).limit(1)
    ).scalar_one_or_none()


def scheme_ids(session: Session) -> list[int]:
    return list(session.execute(select(Scheme.id).order_by(Scheme.dip_deg.desc(), Scheme.ore_width_m.desc())).scalars())


#: A scheme whose tests record no z_demarcation estimates z_L: a profile of tens of fits, for
#: the pooled fit of each likelihood method and again in each held-out fold (the sample
#: data's D45-W40: 27 s of CPU against 2-8 s for a recorded z_L).
ESTIMATED_Z_L_COST = 10.0


def costliest_first(session: Session, ids: list[int]) -> list[int]:
    """``ids`` in the order that ends a batch soonest on several workers: the longest
    analyses first (a long one started last runs alone at the end). Expected cost: the
    scheme's markers, times ``ESTIMATED_Z_L_COST`` when no test records z_demarcation;
    ties keep ``ids``' order."""
    from sqlalchemy import func

    markers = dict(session.execute(select(Test.scheme_id, func.count(Marker.marker_id))
                                   .join(Marker, Marker.test_pk == Test.id)
                                   .where(Test.scheme_id.in_(ids)).group_by(Test.scheme_id)).all())
    recorded = set(session.execute(select(Test.scheme_id).where(Test.scheme_id.in_(ids),
                                                                Test.z_demarcation_m.is_not(None))).scalars())

    def cost(scheme_id: int) -> float:
        return markers.get(scheme_id, 0) * (1.0 if scheme_id in recorded else ESTIMATED_Z_L_COST)

    return sorted(ids, key=lambda sid: -cost(sid))  # sorted() is stable: ties keep their order


@dataclass(frozen=True)
class SchemeOutcome:
    """What the analysis did with one scheme."""

    scheme_id: int
    label: str
    dip_deg: float
    ore_width_m: float
    status: str  # ran | skipped | failed
    reason: str
    seconds: float
    default_fit: FitResult | None = None
    fit_seconds: float = 0.0
    contour_seconds: float = 0.0
    validation_seconds: float = 0.0
    replaced: Replaced = Replaced()  # what went with the old fit
    removed_files: tuple[Path, ...] = ()  # their files, removed
    forced: bool = False  # refitted for --force (else: its inputs changed)
    kept_files: tuple[str, ...] = ()  # their files that could not be removed, with why

    def replaced_note(self) -> str | None:
        """One line saying what the refit removed and why (None: nothing)."""
        if self.status != "ran" or not self.replaced:
            return None
        why = "--force" if self.forced else "its tests, fit unit, laws or code changed"
        files = f" and {len(self.removed_files)} file{'s' if len(self.removed_files) != 1 else ''} " \
                f"({', '.join(str(p) for p in self.removed_files)})" if self.removed_files else ""
        kept = f"; could not remove {', '.join(self.kept_files)}" if self.kept_files else ""
        return (f"{self.label}: refitted ({why}), so what its old fit made is removed: {self.replaced.describe()}"
                f"{files}{kept}; drawlab forecast, stope or design makes them anew from the new fit")


def analyse_one(engine: Engine, scheme_id: int, *, unit: str = "dm", force: bool = False,
                laws: tuple[str, ...] | None = None, out: Path | None = None,
                compute: Callable[..., SchemeAnalysis] | None = None) -> SchemeOutcome:
    """Analyse one scheme, unless its inputs are unchanged: read, compute, then store in a
    short transaction of its own.

    ``out``: the output folder whose forecast, stope and design files of the old fit go with
    their rows (committed and removed together); None leaves files alone. ``compute``: what
    turns the scheme's ``SchemeData`` into its ``SchemeAnalysis``, called as
    ``compute(data, unit, laws=laws)``: the same in a worker process
    (``pipeline.run.workers``); None: ``analyse_scheme`` in this thread.

    A scheme whose stored results were made from the same test contents, unit, laws
    (None: all) and code is skipped (unless ``force``). The markers are read and the fits
    computed holding no write lock (SQLite: many schemes analysed at once never wait on
    each other's computing); the store re-checks the inputs under the write lock: results
    another run stored meanwhile from the same inputs are kept (skipped), and results of
    tests that changed meanwhile are not stored (failed, with the reason; the next run
    analyses the scheme again). An exception is reported as a failed outcome, not raised.
    """
    from pipeline.core.stopping import finishing
    from pipeline.store.db import reading_session, session_factory

    t0 = time.perf_counter()
    label, dip, width = f"scheme {scheme_id}", float("nan"), float("nan")
    removed: list[Path] = []
    kept: list[str] = []
    try:
        with reading_session(engine) as session, session.begin():
            scheme = session.get(Scheme, scheme_id)
            label, dip, width = scheme_label(scheme.dip_deg, scheme.ore_width_m), scheme.dip_deg, scheme.ore_width_m
            # decided from the tests' hashes alone, before any marker is read
            key = inputs_sha256(scheme_tests(session, scheme_id), unit, laws)
            if not force and stored_inputs_sha256(session, scheme_id) == key:
                return SchemeOutcome(scheme_id, label, dip, width, "skipped", "inputs and code unchanged",
                                     time.perf_counter() - t0)
            data = load_scheme(session, scheme_id, unit)
        result = (compute or analyse_scheme)(data, unit, laws=laws)
        with session_factory(engine)() as session:
            session.begin()
            # the scheme's row locked while its results are replaced (PostgreSQL; SQLite's
            # BEGIN IMMEDIATE already serialises writers)
            session.get(Scheme, scheme_id, with_for_update=True)
            if inputs_sha256(scheme_tests(session, scheme_id), unit, laws) != key:
                return SchemeOutcome(scheme_id, label, dip, width, "failed",
                                     "its tests changed while it was analysed (another run stored them): not "
                                     "stored; the next run analyses it again", time.perf_counter() - t0)
            if not force and stored_inputs_sha256(session, scheme_id) == key:
                return SchemeOutcome(scheme_id, label, dip, width, "skipped",
                                     "analysed meanwhile from the same inputs by another run", time.perf_counter() - t0)
            replaced = store_analysis(session, data, result, unit, laws)
            files = replaced.files(out, label) if out is not None else []
            with finishing():  # the rows' commit and their files' removal, both or neither
                session.commit()
                for path in files:
                    try:
                        path.unlink()
                        removed.append(path)
                    except FileNotFoundError:
                        pass
                    except OSError as exc:  # the rows are gone all the same: said in the note
                        kept.append(f"{path} ({exc.strerror or exc})")
    except Exception as exc:  # one scheme's failure must not stop the others
        return SchemeOutcome(scheme_id, label, dip, width, "failed", f"{type(exc).__name__}: {exc}",
                             time.perf_counter() - t0)
    return SchemeOutcome(scheme_id, label, dip, width, "ran",
                         "; ".join(result.notes) or f"{len(data.tests)} tests", time.perf_counter() - t0,
                         result.pooled(DEFAULT_METHOD), result.fit_seconds, result.contour_seconds,
                         result.validation_seconds, replaced, tuple(removed), force, tuple(kept))


def describe(outcome: SchemeOutcome) -> str:
    """One line for the terminal."""
    if outcome.status == "ran":
        fit = outcome.default_fit
        return (f"{outcome.label}: fitted {outcome.reason} in {outcome.seconds:.1f} s"
                + (f" ({fit.status})" if fit else ""))
    if outcome.status == "skipped":
        return f"{outcome.label}: skipped ({outcome.reason})"
    return f"{outcome.label}: FAILED: {outcome.reason}"


def analyse_database(engine: Engine, *, unit: str = "dm", force: bool = False, laws: tuple[str, ...] | None = None,
                     echo: Callable[[str], object] = print) -> list[SchemeOutcome]:
    """``analyse_one`` for every scheme, in order, echoing progress."""
    from pipeline.store.db import session_factory

    with session_factory(engine)() as session:
        ids = scheme_ids(session)
    outcomes = []
    for number, scheme_id in enumerate(ids, start=1):
        outcomes.append(analyse_one(engine, scheme_id, unit=unit, force=force, laws=laws))
        echo(f"[{number}/{len(ids)}] {describe(outcomes[-1])}")
        if note := outcomes[-1].replaced_note():
            echo(f"note: {note}")
    return outcomes
