"""Analysis of a scheme: fits, experimental and theoretical IEZ, their agreement.

``analyse_scheme`` is pure (observations in, results out); it also compares the flow
laws (``pipeline.comparison``) and checks two_zone and the preferred law on held-out
repetitions (``pipeline.validation``). ``load_scheme`` and
``store_analysis`` move data between it and the database; they take a session and
never commit. ``analyse_database`` runs every scheme whose inputs changed, one
transaction each. Positions are stored in m; parameters in the fit's length unit.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from sqlalchemy import Engine, delete, select, update
from sqlalchemy.orm import Session

from models import MARKER_DISCHARGE, DrawStep, Scheme, Test, scheme_label
from models.analysis import FitResult as FitRow
from models.analysis import IEZBoundaryPoint, IEZComparison, LawFitRow, SuspectMarker
from models.design import DesignPredictionRow
from models.validation import HeldoutCheck, MarkerResidual
from pipeline.comparison import LawFit, compare_laws
from pipeline.contours import agreement, experimental_iez, level_contours
from pipeline.fits import DEFAULT_METHOD, METHODS, FitResult, MarkerObservations, fit_scheme
from pipeline.fits.observations import LENGTH_UNITS_M
from pipeline.fits.result import CONTAMINATION
from pipeline.law_names import LAW_NAMES
from pipeline.provenance import code_version, combined_sha256, scheme_inputs_sha256
from pipeline.theory import iez_outline, log_apex_discharge
from pipeline.validation import SchemeValidation, validate_scheme


@dataclass(frozen=True)
class TestInfo:
    pk: int
    test_id: str
    repetition: int
    content_sha256: str
    z_demarcation_m: float | None


@dataclass(frozen=True)
class SchemeData:
    """A scheme's tests and pooled observations, as loaded from the database."""

    scheme_id: int
    dip_deg: float
    ore_width_m: float
    tests: tuple[TestInfo, ...]
    observations: MarkerObservations  # test_index = position in ``tests``

    @property
    def label(self) -> str:
        return scheme_label(self.dip_deg, self.ore_width_m)

    def inputs_sha256(self, unit: str, laws: tuple[str, ...] | None = None) -> str:
        return inputs_sha256(self.tests, unit, laws)

    def seed_key(self) -> str:
        """What seeds the held-out PITs' draws: the tests' contents alone, so reruns are identical."""
        return combined_sha256("pit", *sorted(t.content_sha256 for t in self.tests))

    def fold_z_l(self, unit: str, pooled_z_l: float) -> Callable[[int], float]:
        """z_L [unit] of the fold leaving test index i out: the mean recorded z_demarcation of
        the other tests, or ``pooled_z_l`` when none of them records one."""
        def z_l(i: int) -> float:
            given = [t.z_demarcation_m for j, t in enumerate(self.tests) if j != i and t.z_demarcation_m is not None]
            return round(float(np.mean(given)) / LENGTH_UNITS_M[unit], 9) if given else float(pooled_z_l)
        return z_l

    def z_l_given(self, unit: str) -> float | None:
        """Mean of the tests' recorded z_demarcation [unit], None when no test records one."""
        given = [t.z_demarcation_m for t in self.tests if t.z_demarcation_m is not None]
        # rounded: m -> unit conversion should not turn 2.2 into 2.1999999999999997
        return round(float(np.mean(given)) / LENGTH_UNITS_M[unit], 9) if given else None


@dataclass
class IEZSet:
    """Boundary points (arrays in the fit unit) from one source."""

    source: str
    method: str | None
    test_index: int | None  # None: pooled
    height: np.ndarray
    z: np.ndarray
    x_left: np.ndarray
    x_right: np.ndarray
    ln_q_f: np.ndarray


@dataclass
class SchemeAnalysis:
    fits: list[tuple[int | None, FitResult]] = field(default_factory=list)  # (test index or None, fit)
    iez: list[IEZSet] = field(default_factory=list)
    agreement: list[tuple[str, object]] = field(default_factory=list)  # (method, contours.Agreement)
    notes: list[str] = field(default_factory=list)
    laws: list[LawFit] = field(default_factory=list)  # every flow law, ranked (pooled markers)
    validation: SchemeValidation | None = None  # held-out checks and the pooled fit's residuals
    fit_seconds: float = 0.0
    comparison_seconds: float = 0.0  # the flow laws other than the default fit
    validation_seconds: float = 0.0  # the held-out folds and residuals
    contour_seconds: float = 0.0  # contours, theoretical IEZ and agreement

    def pooled(self, method: str) -> FitResult | None:
        return next((f for i, f in self.fits if i is None and f.method == method), None)


def analyse_scheme(data: SchemeData, unit: str = "dm", methods=METHODS, laws: tuple[str, ...] | None = None
                   ) -> SchemeAnalysis:
    """Fit every method pooled and per repetition; the flow laws (``laws``, None: all; two_zone
    always) and their held-out checks; contours; theoretical IEZ; agreement."""
    t0 = time.perf_counter()
    obs = data.observations
    out = SchemeAnalysis()
    z_l = data.z_l_given(unit)
    for method in methods:
        pooled = fit_scheme(obs, method, z_l)
        out.fits.append((None, pooled))
        # a repetition holds too few markers to tell contamination: it uses the pooled estimates
        fixed = tuple(pooled.estimate[k] for k in CONTAMINATION) if CONTAMINATION[0] in pooled.estimate else None
        if fixed is not None and not all(math.isfinite(v) for v in fixed):
            fixed = None
        for i, test in enumerate(data.tests):
            own = test.z_demarcation_m / LENGTH_UNITS_M[unit] if test.z_demarcation_m is not None else None
            rep = fit_scheme(obs.subset(obs.test_index == i), method, own if own is not None else pooled.z_l,
                             contamination=fixed)
            if own is None:
                rep.z_l_source = "estimated" if pooled.z_l_source == "estimated" else "given"
            out.fits.append((i, rep))

    t_laws = time.perf_counter()
    out.fit_seconds = t_laws - t0
    # the default fit is the two-zone law of the comparison: reused, not refitted
    out.laws = compare_laws(obs, z_l, LAW_NAMES if laws is None else laws, two_zone_fit=out.pooled(DEFAULT_METHOD))
    out.comparison_seconds = time.perf_counter() - t_laws
    default = out.pooled(DEFAULT_METHOD)
    if default is not None:
        out.validation = validate_scheme(obs, default, out.laws, data.fold_z_l(unit, default.z_l), data.seed_key(),
                                         [t.test_id for t in data.tests])
        out.validation_seconds = out.validation.seconds

    reference = out.pooled(DEFAULT_METHOD) if DEFAULT_METHOD in methods else out.pooled(methods[0])
    if reference is None or not reference.usable:
        reference = next((f for i, f in out.fits if i is None and f.usable), None)
    if reference is None:
        out.notes.append("no usable fit: no contours")
        return out
    sigma, z_l_fit = reference.estimate["sigma"], reference.z_l
    for index in [None, *range(len(data.tests))]:
        part = obs if index is None else obs.subset(obs.test_index == index)
        pts = experimental_iez(level_contours(part, z_l_fit, sigma))
        out.iez.append(IEZSet("experimental", None, index, pts.height, pts.z, pts.x_left, pts.x_right, pts.ln_q_f))

    exp = out.iez[0]
    heights = np.unique(exp.height)
    levels = obs.levels()
    for method in methods:
        fit = out.pooled(method)
        if fit is None or not fit.usable:
            continue
        p = fit.params()
        hh, zz = np.meshgrid(heights, levels, indexing="ij")
        keep = zz <= hh
        left, right = iez_outline(hh[keep], zz[keep], p)
        ok = np.isfinite(left)
        h_k, z_k = hh[keep][ok], zz[keep][ok]
        out.iez.append(IEZSet("theoretical", method, None, h_k, z_k, left[ok], right[ok],
                              log_apex_discharge(h_k, p)))
        for h in heights:
            sel_e = exp.height == h
            zs = exp.z[sel_e]
            t_left, t_right = iez_outline(h, zs, p)
            out.agreement.append((method, agreement(h, zs, exp.x_left[sel_e], exp.x_right[sel_e], t_left, t_right)))
    out.contour_seconds = (time.perf_counter() - t0 - out.fit_seconds - out.comparison_seconds
                           - out.validation_seconds)
    return out


def scheme_tests(session: Session, scheme_id: int) -> tuple[TestInfo, ...]:
    """The scheme's tests (no markers): enough to tell whether its inputs changed."""
    tests = session.execute(
        select(Test.id, Test.test_id, Test.repetition, Test.content_sha256, Test.z_demarcation_m)
        .where(Test.scheme_id == scheme_id).order_by(Test.repetition, Test.test_id)
    ).all()
    return tuple(TestInfo(*row) for row in tests)


def inputs_sha256(tests: tuple[TestInfo, ...], unit: str, laws: tuple[str, ...] | None = None) -> str:
    """What a scheme's results are made from: its tests' contents, the fit unit, the laws compared, the code."""
    return scheme_inputs_sha256((t.content_sha256 for t in tests), unit, laws)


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
    density = dict(session.execute(select(Test.id, Test.bulk_density_kg_m3 * Test.model_thickness_m)
                                   .where(Test.id.in_(pks))).all())
    cum: dict[int, list[float]] = {pk: [] for pk in pks}
    for pk, mass in session.execute(select(DrawStep.test_pk, DrawStep.cumulative_mass_kg)
                                    .where(DrawStep.test_pk.in_(pks)).order_by(DrawStep.test_pk, DrawStep.step)):
        cum[pk].append(mass / density[pk])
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
        preferred=bool(lf.preferred), lrt_against=lf.lrt_against, lrt_p_value=_none_if_nan(lf.lrt_p_value),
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


def store_analysis(session: Session, data: SchemeData, result: SchemeAnalysis, unit: str,
                   laws: tuple[str, ...] | None = None) -> None:
    """Replace the scheme's derived rows with ``result`` (no commit); ``laws`` as analysed
    (None: all), for the inputs key.

    The suspect markers of every pooled fit that has them (``robust``) go to ``suspect_marker_row``.
    """
    session.execute(delete(SuspectMarker).where(SuspectMarker.fit_id.in_(
        select(FitRow.id).where(FitRow.scheme_id == data.scheme_id))))
    # design predictions too: they were made from the old fit and tests (forecasts go with their fit row)
    for table in (FitRow, IEZBoundaryPoint, IEZComparison, LawFitRow, HeldoutCheck, MarkerResidual,
                  DesignPredictionRow):
        session.execute(delete(table).where(table.scheme_id == data.scheme_id))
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
                        max_distance_m=_none_if_nan(a.max_distance * m), overlap=_none_if_nan(a.overlap))
                   for method, a in result.agreement]
    if comparisons:
        session.execute(IEZComparison.__table__.insert(), comparisons)
    session.execute(update(Test).where(Test.scheme_id == data.scheme_id).values(stale=False))


def stored_inputs_sha256(session: Session, scheme_id: int) -> str | None:
    """The inputs hash the scheme's stored results were made from (None: nothing stored)."""
    return session.execute(
        select(FitRow.inputs_sha256).where(FitRow.scheme_id == scheme_id).limit(1)
    ).scalar_one_or_none()


def scheme_ids(session: Session) -> list[int]:
    return list(session.execute(select(Scheme.id).order_by(Scheme.dip_deg.desc(), Scheme.ore_width_m.desc())).scalars())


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


def analyse_one(engine: Engine, scheme_id: int, *, unit: str = "dm", force: bool = False,
                laws: tuple[str, ...] | None = None) -> SchemeOutcome:
    """Analyse one scheme, unless its inputs are unchanged: read, compute, then store in a
    short transaction of its own.

    A scheme whose stored results were made from the same test contents, unit, laws
    (None: all) and code is skipped (unless ``force``). The markers are read and the fits
    computed holding no write lock (SQLite: many schemes analysed at once never wait on
    each other's computing); the store re-checks the inputs under the write lock: results
    another run stored meanwhile from the same inputs are kept (skipped), and results of
    tests that changed meanwhile are not stored (failed, with the reason; the next run
    analyses the scheme again). An exception is reported as a failed outcome, not raised.
    """
    from pipeline.db import reading_session, session_factory

    t0 = time.perf_counter()
    label, dip, width = f"scheme {scheme_id}", float("nan"), float("nan")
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
        result = analyse_scheme(data, unit, laws=laws)
        with session_factory(engine).begin() as session:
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
            store_analysis(session, data, result, unit, laws)
    except Exception as exc:  # one scheme's failure must not stop the others
        return SchemeOutcome(scheme_id, label, dip, width, "failed", f"{type(exc).__name__}: {exc}",
                             time.perf_counter() - t0)
    return SchemeOutcome(scheme_id, label, dip, width, "ran",
                         "; ".join(result.notes) or f"{len(data.tests)} tests", time.perf_counter() - t0,
                         result.pooled(DEFAULT_METHOD), result.fit_seconds, result.contour_seconds,
                         result.validation_seconds)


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
    from pipeline.db import session_factory

    with session_factory(engine)() as session:
        ids = scheme_ids(session)
    outcomes = []
    for number, scheme_id in enumerate(ids, start=1):
        outcomes.append(analyse_one(engine, scheme_id, unit=unit, force=force, laws=laws))
        echo(f"[{number}/{len(ids)}] {describe(outcomes[-1])}")
    return outcomes
