"""One scheme's analysis, pure: fits, flow laws, held-out check, experimental and theoretical IEZ.

``analyse_scheme`` takes a scheme's pooled observations (``SchemeData``) and returns every
fit (each method pooled and per repetition), the ranked flow laws
(``pipeline.analysis.comparison``), the held-out check of two_zone and the preferred law
(``pipeline.analysis.heldout``), the experimental IEZ (``pipeline.analysis.contours``),
the fitted outlines and their agreement. ``pipeline.store.analysis`` loads its input and
stores its result. Parameters and positions are in the fit's length unit.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pipeline.analysis.comparison import LawFit, compare_laws, fit_law, nested_start
from pipeline.analysis.contours import agreement, experimental_iez, level_contours
from pipeline.analysis.heldout import SchemeValidation, marker_pits, predictor_of_law, uniforms_for, validate_scheme
from pipeline.analysis.walls import Walls, beyond_shares, law_beyond_shares, walls_reason
from pipeline.core.names import LAW_NAMES, scheme_label
from pipeline.core.provenance import combined_sha256, scheme_inputs_sha256
from pipeline.core.units import LENGTH_UNITS_M
from pipeline.model.fits import DEFAULT_METHOD, METHODS, FitResult, MarkerObservations, fit_scheme
from pipeline.model.fits.demarcation import LIKELIHOOD_METHODS
from pipeline.model.fits.result import CONTAMINATION
from pipeline.model.fits.robust import SUSPECT_PROBABILITY
from pipeline.model.fits.status import add_failed_check
from pipeline.model.laws import make_law
from pipeline.model.stats.structure import ResidualCheck, check_fit_residuals, check_law_residuals, relabel_suspects
from pipeline.model.theory import iez_outline, log_apex_discharge


@dataclass(frozen=True)
class TestInfo:
    pk: int
    test_id: str
    repetition: int
    content_sha256: str
    z_demarcation_m: float | None
    footwall_x0_m: float | None = None  # the ore body's walls at the drawpoint's level, when recorded
    hanging_wall_x0_m: float | None = None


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

    def fold_z_l(self, unit: str) -> Callable[[int], float | None]:
        """z_L [unit] of the fold leaving test index i out: the mean recorded z_demarcation of
        the other tests, or None (estimated in the fold) when none of them records one."""
        def z_l(i: int) -> float | None:
            given = [t.z_demarcation_m for j, t in enumerate(self.tests) if j != i and t.z_demarcation_m is not None]
            return round(float(np.mean(given)) / LENGTH_UNITS_M[unit], 9) if given else None
        return z_l

    def walls(self, unit: str) -> Walls:
        """Where the tests say the walls stand [unit] (the mean of those that record them)."""
        def mean(values):
            given = [v for v in values if v is not None]
            return round(float(np.mean(given)) / LENGTH_UNITS_M[unit], 9) if given else None
        return Walls(mean(t.footwall_x0_m for t in self.tests), mean(t.hanging_wall_x0_m for t in self.tests))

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
    residual_check: ResidualCheck | None = None  # the check ``residuals`` of the pooled default fit
    walls: Walls = field(default_factory=lambda: Walls(None, None))
    wall_shares: dict = field(default_factory=dict)  # (method, draw height) -> share of the IEZ beyond a wall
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
    chosen_laws = LAW_NAMES if laws is None else laws
    # the law nested in two_zone first: its optimum starts the pooled fits too
    prefitted = {"one_zone": fit_law(make_law("one_zone"), obs)} if "one_zone" in chosen_laws else {}
    nested = [st for st in [nested_start(prefitted.get("one_zone"), "two_zone")] if st is not None]
    for method in methods:
        pooled = fit_scheme(obs, method, z_l, starts=nested if method in LIKELIHOOD_METHODS else None)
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
    out.laws = compare_laws(obs, z_l, chosen_laws, two_zone_fit=out.pooled(DEFAULT_METHOD), prefitted=prefitted)
    out.comparison_seconds = time.perf_counter() - t_laws
    default = out.pooled(DEFAULT_METHOD)
    if default is not None:
        out.validation = validate_scheme(obs, default, out.laws, data.fold_z_l(unit), data.seed_key(),
                                         [t.test_id for t in data.tests])
        out.validation_seconds = out.validation.seconds
        _judge_residuals(out, obs, default, data.seed_key())
    out.walls = data.walls(unit)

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
    _judge_walls(out, heights, obs.dip_deg)
    _sync_two_zone_law(out)
    out.contour_seconds = (time.perf_counter() - t0 - out.fit_seconds - out.comparison_seconds
                           - out.validation_seconds)
    return out


def _judge_residuals(out: SchemeAnalysis, obs: MarkerObservations, default: FitResult, seed_key: str) -> None:
    """The check ``residuals`` on the pooled default fit, and its suspects in a flagged cluster
    relabelled ``misfit`` (in place)."""
    residual = out.validation.residual if out.validation is not None else None
    if residual is None or not default.usable:
        return
    rng = np.random.default_rng(int(combined_sha256(seed_key, "residuals")[:16], 16))
    out.residual_check = check = check_fit_residuals(obs, default, residual, rng=rng)
    if not check.passed:
        add_failed_check(default, "residuals", check.message)
    default.suspects = relabel_suspects(obs, default.suspects, check)
    _judge_law_residuals(out.laws, obs, seed_key)


def _judge_law_residuals(laws: list[LawFit], obs: MarkerObservations, seed_key: str) -> None:
    """The check ``residuals`` on every other usable law of the comparison, as on the default
    fit (the same uniforms, tests and level): a law left with structure is not ``ok`` either."""
    uniforms = uniforms_for(seed_key, obs.x.size)
    for lf in laws:
        pred = predictor_of_law(lf) if lf.model != "two_zone" else None
        if pred is None:
            continue
        _, residual, _ = marker_pits(obs, pred, uniforms)
        rng = np.random.default_rng(int(combined_sha256(seed_key, "residuals", lf.model)[:16], 16))
        with np.errstate(all="ignore"):
            mu = np.asarray(pred.mu(obs.x, obs.z), float)
        check = check_law_residuals(obs, mu, lf.estimate, residual, suspect_probability=SUSPECT_PROBABILITY, rng=rng)
        if not check.passed:
            add_failed_check(lf, "residuals", check.message)


def _judge_walls(out: SchemeAnalysis, heights: np.ndarray, dip_deg: float) -> None:
    """Every usable fit's IEZ, and every other law's, against the walls at the draw heights:
    its largest share beyond them, and the check ``walls`` (in place); per height for the
    pooled fits."""
    if not out.walls.known or heights.size == 0:
        return
    for index, fit in out.fits:
        if not fit.usable:
            continue
        shares = beyond_shares(heights, fit.params(), out.walls)
        fit.beyond_wall_share = float(np.nanmax(shares)) if np.isfinite(shares).any() else math.nan
        if index is None:
            out.wall_shares.update({(fit.method, float(h)): float(v) for h, v in zip(heights, shares)})
        if reason := walls_reason(heights, shares):
            add_failed_check(fit, "walls", reason)
    for lf in out.laws:  # the other laws by the same check (two_zone is the default fit: synced)
        if lf.model == "two_zone" or not lf.usable:
            continue
        law = make_law(lf.model)
        shares = law_beyond_shares(heights, law, lf.theta(law), dip_deg, out.walls)
        if reason := walls_reason(heights, shares):
            add_failed_check(lf, "walls", reason)


def _sync_two_zone_law(out: SchemeAnalysis) -> None:
    """The two_zone law of the comparison is the default fit: it says what its checks found."""
    default = out.pooled(DEFAULT_METHOD)
    for lf in out.laws:
        if lf.model == "two_zone" and default is not None and default.usable:
            lf.status, lf.message, lf.checks_failed = default.status, default.message, tuple(default.checks_failed)


def inputs_sha256(tests: tuple[TestInfo, ...], unit: str, laws: tuple[str, ...] | None = None) -> str:
    """What a scheme's results are made from: its tests' contents, the fit unit, the laws compared, the code."""
    return scheme_inputs_sha256((t.content_sha256 for t in tests), unit, laws)
