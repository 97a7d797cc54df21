"""Out-of-sample check of a scheme's fits: leave one repetition out, predict it (pure).

For a scheme with at least two repetitions, each fold fits the model to the other
repetitions and predicts every marker of the one left out. The predictive distribution
of a marker's record is the plug-in one: the law's ln Q0 at the fold's estimates, the
fold's sigma, and the fold's contamination terms p_misread and p_lost (they are part of
the default likelihood, so they are part of what the model predicts; ``stats.pit``). Its
randomized PIT, with one U(0, 1) draw per marker from a seed fixed by the scheme's test
contents, is summarised by ``stats.pit.pit_summary``. The pooled fit's randomized
quantile residuals come from the same draws. No storage, no I/O.

Nothing of the held-out repetition enters its fold: the fold fits the other repetitions'
markers only, and estimates what the pooled fit estimated from them. z_L is the mean
recorded z_demarcation of the fold's own repetitions; when they record none it is
estimated again in the fold, by its own profile (``fits.demarcation``), each level of it
started from the pooled profile's estimates there (a start, not an answer: the walks and
fresh starts run wherever it does not give an ``ok`` fit; tests/validation show it finds
the same optimum as a profile from nothing). With z_L given, a fold keeps the better of
two fits: started from the pooled estimates and from the method's own start. The law
other than two_zone that is checked (the preferred one, or both of a pair the data do
not tell apart) was chosen on all repetitions: its choice is not held out, its fit is.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from pipeline.analysis.comparison import LawFit, chosen, fit_law
from pipeline.model.fits import DEFAULT_METHOD, FITTERS, FitResult, MarkerObservations, fit_scheme, judge_identified
from pipeline.model.fits.result import CONTAMINATION
from pipeline.model.laws import make_law
from pipeline.model.stats.pit import log_predictive, pit_summary, randomized_pit, record_cdf_bounds
from pipeline.model.theory import log_discharge

CALIBRATION_P = 0.05  # a KS p-value below this: the held-out PITs are not uniform
COVERAGE_90_RANGE = (0.85, 0.95)  # the 90 % predictive intervals' coverage of held-out markers


@dataclass(frozen=True)
class Predictor:
    """A fitted model's predictive distribution of a marker's record."""

    model: str
    mu: Callable  # (x, z) [U] -> ln Q0 [ln U**2]
    sigma: float
    p_misread: float = 0.0
    p_lost: float = 0.0


def _contamination(estimate: dict) -> tuple[float, float]:
    values = [estimate.get(k, 0.0) for k in CONTAMINATION]
    return tuple(float(v) if v is not None and math.isfinite(v) else 0.0 for v in values)


def predictor_of_fit(fit: FitResult) -> Predictor | None:
    """The two-zone predictor of a usable fit (None otherwise)."""
    if fit is None or not fit.usable:
        return None
    params = fit.params()
    return Predictor("two_zone", lambda x, z: log_discharge(x, z, params), float(fit.estimate["sigma"]),
                     *_contamination(fit.estimate))


def predictor_of_law(lf: LawFit) -> Predictor | None:
    """The predictor of a usable fit of a law other than two_zone (None otherwise)."""
    if lf is None or not lf.usable:
        return None
    law = make_law(lf.model)
    theta = lf.theta(law)
    return Predictor(lf.model, lambda x, z: law.log_discharge(x, z, theta), float(lf.estimate["sigma"]),
                     *_contamination(lf.estimate))


def marker_pits(obs: MarkerObservations, pred: Predictor, uniforms) -> tuple[np.ndarray, ...]:
    """(PIT, randomized quantile residual, ln predictive probability) of every marker of ``obs``."""
    with np.errstate(all="ignore"):
        mu = np.asarray(pred.mu(obs.x, obs.z), float)
        ln_total, n_steps = obs.ln_total(), obs.n_steps()
        bounds = record_cdf_bounds(mu, pred.sigma, obs.ln_lo, obs.ln_hi, ln_total, obs.step, n_steps,
                                   pred.p_misread, pred.p_lost)
        pit, residual = randomized_pit(bounds, uniforms)
        log_prob = log_predictive(mu, pred.sigma, obs.ln_lo, obs.ln_hi, ln_total, n_steps,
                                  pred.p_misread, pred.p_lost)
    return pit, residual, log_prob


def uniforms_for(seed_key: str, n: int) -> np.ndarray:
    """n U(0, 1) draws seeded from ``seed_key`` (the scheme's test contents): reruns are identical."""
    seed = int(hashlib.sha256(seed_key.encode()).hexdigest()[:16], 16)
    return np.random.default_rng(seed).uniform(size=n)


@dataclass
class Validation:
    """The held-out check of one model on one scheme."""

    model: str
    status: str  # ok | suspect (a fold failed, or the PITs are not uniform) | failed (no prediction)
    message: str
    n_folds: int = 0
    n_markers: int = 0
    coverage_90: float = math.nan
    log_score: float = math.nan
    ks_statistic: float = math.nan
    ks_p_value: float = math.nan
    pit: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per pooled marker; NaN: not predicted
    residual: np.ndarray = field(default_factory=lambda: np.zeros(0))
    seconds: float = 0.0


#: (training markers, held-out test index) -> (predictor, status, message, failed checks)
FoldFitter = Callable[[MarkerObservations, int], tuple[Predictor | None, str, str, set]]
#: A fold whose fit failed one of these stopped at a doubtful optimum: the check is suspect.
#: (A fold of fewer repetitions may leave a parameter unidentified: it still predicts.)
OPTIMISER_CHECKS = ("converged", "information", "moved", "bounds")


def two_zone_folds(pooled: FitResult, fold_z_l: Callable[[int], float]) -> FoldFitter:
    """Fold fits of the default two-zone fit, started from the pooled estimates."""

    def fit(train: MarkerObservations, held_out: int):
        z_l = fold_z_l(held_out)
        if z_l is None:  # estimated in the fold, by its own profile
            res = fit_scheme(train, DEFAULT_METHOD, None, warm=pooled.z_l_profile_estimates,
                             warm_profile=pooled.z_l_profile)
            return predictor_of_fit(res), res.status, res.message, set(res.checks_failed)
        fresh = fit_scheme(train, DEFAULT_METHOD, z_l)
        try:
            carried = FITTERS[DEFAULT_METHOD](train, z_l, start=pooled.estimate)
            judge_identified(carried)
        except Exception:  # an unlucky start: the method's own start decides
            carried = None
        res = fresh
        if carried is not None and carried.usable and (not fresh.usable or carried.objective < fresh.objective - 1e-9):
            res = carried
        return predictor_of_fit(res), res.status, res.message, set(res.checks_failed)

    return fit


def law_folds(pooled: LawFit) -> FoldFitter:
    """Fold fits of a law other than two_zone, started from its pooled estimates."""
    law = make_law(pooled.model)

    def fit(train: MarkerObservations, held_out: int):
        lf = fit_law(law, train, start=pooled.estimate)
        return predictor_of_law(lf), lf.status, lf.message, set(lf.checks_failed)

    return fit


def leave_one_out(obs: MarkerObservations, model: str, fold_fit: FoldFitter, uniforms,
                  labels: Sequence[str] | None = None) -> Validation:
    """Leave each repetition (test index) out in turn, fit the rest, predict it.

    ``labels``: a name per test index for the messages (the test ids). A fold whose fit
    failed an optimiser's check (OPTIMISER_CHECKS), held-out markers without a finite PIT,
    PITs that are not uniform (CALIBRATION_P) or a 90 % coverage outside COVERAGE_90_RANGE
    make the check ``suspect``."""
    t0 = time.perf_counter()
    tests = np.unique(obs.test_index)
    pit = np.full(obs.x.size, np.nan)
    residual = np.full(obs.x.size, np.nan)
    log_prob = np.full(obs.x.size, np.nan)
    if tests.size < 2:
        return Validation(model, "failed", f"{tests.size} repetition: a held-out check needs at least 2",
                          pit=pit, residual=residual, seconds=time.perf_counter() - t0)
    problems = []
    for t in tests:
        held = obs.test_index == t
        name = labels[t] if labels is not None else f"test {t + 1}"
        try:
            pred, status, message, fold_checks = fold_fit(obs.subset(~held), int(t))
        except Exception as exc:  # a numerical failure is a result, not a crash
            pred, status, message, fold_checks = None, "failed", f"{type(exc).__name__}: {exc}", set()
        if pred is None:
            problems.append(f"{name} left out: fit {status}: {message}")
            continue
        if fold_checks & set(OPTIMISER_CHECKS):  # it still predicts, but only as well as its optimum
            problems.append(f"{name} left out: the fold's fit is {status} ({message})")
        pit[held], residual[held], log_prob[held] = marker_pits(obs.subset(held), pred, np.asarray(uniforms)[held])
        if lost := int(np.count_nonzero(~np.isfinite(pit[held]))):
            problems.append(f"{name} left out: {lost} of {int(held.sum())} markers without a finite PIT")
    done = np.isfinite(pit)
    n_folds = len({t for t in tests if np.isfinite(pit[obs.test_index == t]).any()})
    if n_folds == 0:
        return Validation(model, "failed", "; ".join(problems), pit=pit, residual=residual,
                          seconds=time.perf_counter() - t0)
    s = pit_summary(pit[done], log_prob[done])
    messages = list(problems)
    if not math.isfinite(s["log_score"]):
        messages.append("a held-out record has predictive probability 0")
    if s["ks_p_value"] < CALIBRATION_P:
        messages.append(f"held-out PITs not uniform (KS p = {s['ks_p_value']:.2g} < {CALIBRATION_P:g}): "
                        "the fitted model does not predict the left-out repetitions")
    lo, hi = COVERAGE_90_RANGE
    if not lo <= s["coverage_90"] <= hi:
        messages.append(f"the 90 % predictive intervals cover {s['coverage_90']:.3f} of the held-out markers "
                        f"(outside {lo:g}-{hi:g}): the predictive spread is "
                        f"{'too narrow' if s['coverage_90'] < lo else 'too wide'}")
    status = "suspect" if messages else "ok"
    return Validation(model, status, "; ".join(messages) or f"{n_folds} folds, {int(done.sum())} markers predicted",
                      n_folds, int(done.sum()), s["coverage_90"], s["log_score"], s["ks_statistic"],
                      s["ks_p_value"], pit, residual, time.perf_counter() - t0)


@dataclass
class SchemeValidation:
    """Held-out checks of a scheme's models and its pooled fit's residuals (per pooled marker)."""

    checks: list[Validation] = field(default_factory=list)
    pit: np.ndarray | None = None  # pooled default fit: randomized PIT
    residual: np.ndarray | None = None  # Phi^-1(PIT)
    heldout_pit: np.ndarray | None = None  # two_zone, marker predicted by the fold that left its test out
    heldout_residual: np.ndarray | None = None
    seconds: float = 0.0


def validate_scheme(obs: MarkerObservations, pooled: FitResult | None, laws: list[LawFit],
                    fold_z_l: Callable[[int], float], seed_key: str,
                    labels: Sequence[str] | None = None) -> SchemeValidation:
    """Held-out checks of two_zone (the default fit) and of the laws the comparison chose when
    another (``comparison.chosen``), and the pooled default fit's randomized quantile residuals.

    ``fold_z_l(i)``: z_L [U] of the fold leaving test index i out, None to estimate it there."""
    t0 = time.perf_counter()
    out = SchemeValidation()
    v = uniforms_for(seed_key, obs.x.size)
    pred = predictor_of_fit(pooled)
    if pred is not None:
        out.pit, out.residual, _ = marker_pits(obs, pred, v)
        check = leave_one_out(obs, "two_zone", two_zone_folds(pooled, fold_z_l), v, labels)
    else:
        check = Validation("two_zone", "failed", "the pooled default fit failed: nothing to start the folds from")
    out.checks.append(check)
    if check.pit.size:
        out.heldout_pit, out.heldout_residual = check.pit, check.residual
    for lf in chosen(laws):  # the preferred law, or both of a pair not told apart
        if lf.model != "two_zone" and lf.usable:
            out.checks.append(leave_one_out(obs, lf.model, law_folds(lf), v, labels))
    out.seconds = time.perf_counter() - t0
    return out
