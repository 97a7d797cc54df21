"""The held-out check's verdicts and words (pipeline.analysis.heldout.leave_one_out) on folds
whose predictor is known: the true model, or one made too narrow or too wide. No fit runs,
so each figure can be checked against the PITs computed here."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from pipeline.analysis.heldout import (CALIBRATION_P, COVERAGE_90_RANGE, OPTIMISER_CHECKS, Predictor, leave_one_out,
                                       marker_pits, predictor_of_fit, predictor_of_law, uniforms_for)
from pipeline.model.fits.result import FitResult
from pipeline.model.stats.pit import pit_summary
from pipeline.model.synthetic import Layout, simulated_observations, table1_schemes
from pipeline.model.theory import log_discharge

SPEC = table1_schemes()[0]
OBS = simulated_observations(SPEC, Layout(), [81, 82, 83])
V = uniforms_for("verdicts", OBS.x.size)


def true_predictor(sigma_factor=1.0):
    params = SPEC.params
    return Predictor("two_zone", lambda x, z: log_discharge(x, z, params), Layout().sigma * sigma_factor)


def folds(pred, status="ok", message="", checks=frozenset()):
    return lambda train, held_out: (pred, status, message, set(checks))


def test_each_figure_is_the_summary_of_the_folds_pits():
    check = leave_one_out(OBS, "two_zone", folds(true_predictor()), V)
    pit, _, log_prob = marker_pits(OBS, true_predictor(), V)
    s = pit_summary(pit, log_prob)
    assert (check.status, check.n_folds, check.n_markers) == ("ok", 3, OBS.x.size)
    assert check.message == f"3 folds, {OBS.x.size} markers predicted"
    assert (check.coverage_90, check.log_score, check.ks_statistic, check.ks_p_value) == \
        (s["coverage_90"], s["log_score"], s["ks_statistic"], s["ks_p_value"])
    np.testing.assert_array_equal(check.pit, pit)
    assert check.model == "two_zone" and 0 < check.seconds < 60


@pytest.mark.parametrize("factor, spread", [(0.3, "too narrow")])  # wider: the censoring keeps coverage < 0.95
def test_a_predictive_spread_off_the_data_is_named(factor, spread):
    check = leave_one_out(OBS, "two_zone", folds(true_predictor(factor)), V)
    lo, hi = COVERAGE_90_RANGE
    assert check.status == "suspect" and check.ks_p_value < CALIBRATION_P
    assert check.message == (
        f"held-out PITs not uniform (KS p = {check.ks_p_value:.2g} < {CALIBRATION_P:g}): the fitted model does not "
        f"predict the left-out repetitions; the 90 % predictive intervals cover {check.coverage_90:.3f} of the "
        f"held-out markers (outside {lo:g}-{hi:g}): the predictive spread is {spread}")


def test_a_fold_that_fails_or_raises_is_named_and_the_others_still_predict():
    honest = true_predictor()

    def fitter(train, held_out):
        if held_out == 0:
            raise ValueError("singular matrix")
        if held_out == 1:
            return None, "failed", "too few drawn markers", set()
        return honest, "ok", "", set()

    check = leave_one_out(OBS, "two_zone", fitter, V)
    third = OBS.test_index == 2
    assert check.status == "suspect" and check.n_folds == 1 and check.n_markers == int(third.sum())
    assert check.message.startswith("test 1 left out: fit failed: ValueError: singular matrix; "
                                    "test 2 left out: fit failed: too few drawn markers")
    assert np.isnan(check.pit[~third]).all() and np.isfinite(check.pit[third]).all()
    assert check.residual.dtype == float and np.isnan(check.residual[~third]).all()
    labelled = leave_one_out(OBS, "two_zone", fitter, V, labels=["R1", "R2", "R3"])
    assert labelled.message.startswith("R1 left out: fit failed: ValueError: singular matrix; R2 left out")


def test_no_fold_predicting_is_a_failed_check_with_every_reason():
    check = leave_one_out(OBS, "one_zone", folds(None, "failed", "did not converge"), V)
    assert (check.model, check.status, check.n_folds) == ("one_zone", "failed", 0)
    assert check.message == "; ".join(f"test {t} left out: fit failed: did not converge" for t in (1, 2, 3))
    assert check.pit.shape == check.residual.shape == (OBS.x.size,) and np.isnan(check.pit).all()
    assert np.isnan(check.residual).all() and 0 < check.seconds < 60  # the time it took, not a default


def test_only_an_optimisers_check_makes_a_predicting_fold_suspect():
    unidentified = leave_one_out(OBS, "two_zone", folds(true_predictor(), "suspect", "f not identified",
                                                        {"identified"}), V)
    assert unidentified.status == "ok"  # a fold of fewer repetitions may leave a parameter open
    for name in OPTIMISER_CHECKS:
        check = leave_one_out(OBS, "two_zone", folds(true_predictor(), "suspect", f"{name}: x", {name}), V)
        assert check.status == "suspect" and check.n_folds == 3
        assert check.message.startswith(f"test 1 left out: the fold's fit is suspect ({name}: x)")


def test_one_repetition_says_how_many_it_has():
    one = OBS.subset(OBS.test_index == 0)
    check = leave_one_out(one, "two_zone", folds(true_predictor()), V[:one.x.size])
    assert (check.model, check.status, check.message) == ("two_zone", "failed",
                                                          "1 repetition: a held-out check needs at least 2")
    assert check.pit.shape == check.residual.shape == (one.x.size,) and 0 < check.seconds < 60
    two = OBS.subset(OBS.test_index < 2)
    assert leave_one_out(two, "two_zone", folds(true_predictor()), V[:two.x.size]).n_folds == 2


def test_a_record_the_model_gives_no_chance_is_named():
    # a predictor certain that nothing is drawn: the drawn records have predictive probability 0
    never = dataclasses.replace(true_predictor(), mu=lambda x, z: np.full(np.shape(x), np.inf))
    check = leave_one_out(OBS, "two_zone", folds(never), V)
    assert check.status == "suspect" and "a held-out record has predictive probability 0" in check.message.split("; ")


def test_predictors_carry_the_fits_contamination_and_none_for_a_failed_fit():
    estimate = dict(alpha=1.0, beta=1.0, alpha1=0.5, beta1=1.0, f=2.0, sigma=0.3, p_misread=0.04, p_lost=np.nan)
    fit = FitResult("robust", "ok", "", "dm", 55.0, estimate=estimate, z_l=2.5)
    pred = predictor_of_fit(fit)
    assert (pred.model, pred.sigma, pred.p_misread, pred.p_lost) == ("two_zone", 0.3, 0.04, 0.0)
    x, z = np.array([0.1, -0.2]), np.array([1.0, 3.0])
    np.testing.assert_array_equal(pred.mu(x, z), log_discharge(x, z, fit.params()))
    no_shares = predictor_of_fit(dataclasses.replace(fit, estimate=dict(estimate, p_misread=None)))
    assert (no_shares.p_misread, no_shares.p_lost) == (0.0, 0.0)
    censored = {k: v for k, v in estimate.items() if not k.startswith("p_")}  # no shares fitted
    assert (predictor_of_fit(dataclasses.replace(fit, estimate=censored)).p_misread,
            predictor_of_fit(dataclasses.replace(fit, estimate=censored)).p_lost) == (0.0, 0.0)
    assert predictor_of_fit(dataclasses.replace(fit, status="failed")) is None and predictor_of_fit(None) is None
    assert predictor_of_law(None) is None


def test_the_draws_are_seeded_by_the_key_alone():
    a = uniforms_for("D55-W40:abc", 5)
    assert np.array_equal(a, uniforms_for("D55-W40:abc", 5)) and not np.array_equal(a, uniforms_for("other", 5))
    seed = int(__import__("hashlib").sha256(b"D55-W40:abc").hexdigest()[:16], 16)
    assert np.array_equal(a, np.random.default_rng(seed).uniform(size=5))
    assert math.isclose(float(np.mean(uniforms_for("k", 20000))), 0.5, abs_tol=0.01)


def test_without_a_pooled_fit_the_check_fails_and_only_usable_other_laws_are_checked():
    from pipeline.analysis.comparison import LawFit
    from pipeline.analysis.heldout import validate_scheme

    failed_law = LawFit("one_zone", "failed", "did not converge", preferred=True)
    two_zone = LawFit("two_zone", "ok", "", loglik=-100.0, preferred=True)
    for laws in ([], [failed_law], [two_zone]):
        sv = validate_scheme(OBS, None, laws, lambda _: SPEC.params.z_l, "k")
        (check,) = sv.checks
        assert (check.model, check.status, check.message) == (
            "two_zone", "failed", "the pooled default fit failed: nothing to start the folds from")
        assert sv.pit is None and sv.heldout_pit is None and 0 <= sv.seconds < 60


def test_a_laws_predictor_is_its_own_law_with_its_contamination():
    from pipeline.analysis.comparison import LawFit
    from pipeline.model.laws import make_law

    law = make_law("one_zone")
    estimate = dict(zip(law.names, [1.3, 0.8]), sigma=0.25, p_misread=0.02, p_lost=0.01)
    pred = predictor_of_law(LawFit("one_zone", "ok", "", loglik=-100.0, estimate=estimate))
    assert (pred.model, pred.sigma, pred.p_misread, pred.p_lost) == ("one_zone", 0.25, 0.02, 0.01)
    x, z = np.array([0.1, -0.2]), np.array([1.0, 3.0])
    np.testing.assert_array_equal(pred.mu(x, z), law.log_discharge(x, z, np.array([1.3, 0.8])))
    assert predictor_of_law(LawFit("one_zone", "failed", "did not converge", loglik=-100.0, estimate=estimate)) is None


def test_a_contaminated_predictor_predicts_with_both_shares_in_their_places():
    from pipeline.model.stats.pit import log_predictive, randomized_pit, record_cdf_bounds

    pred = dataclasses.replace(true_predictor(), p_misread=0.05, p_lost=0.2)
    pit, residual, log_prob = marker_pits(OBS, pred, V)
    mu = pred.mu(OBS.x, OBS.z)
    bounds = record_cdf_bounds(mu, pred.sigma, OBS.ln_lo, OBS.ln_hi, OBS.ln_total(), OBS.step, OBS.n_steps(),
                               0.05, 0.2)
    np.testing.assert_array_equal(pit, randomized_pit(bounds, V)[0])
    np.testing.assert_array_equal(log_prob, log_predictive(mu, pred.sigma, OBS.ln_lo, OBS.ln_hi, OBS.ln_total(),
                                                           OBS.n_steps(), 0.05, 0.2))


def test_a_spread_far_too_wide_is_named_too_wide():
    # drawn markers only, predicted with ten times the spread: every PIT lies near the middle,
    # so the 90 % intervals cover nearly all of them (censored records could not show this)
    drawn = OBS.subset(OBS.drawn)
    v = V[OBS.drawn]
    check = leave_one_out(drawn, "two_zone", folds(true_predictor(10.0)), v)
    lo, hi = COVERAGE_90_RANGE
    assert check.coverage_90 > hi and check.status == "suspect"
    assert (f"the 90 % predictive intervals cover {check.coverage_90:.3f} of the held-out markers "
            f"(outside {lo:g}-{hi:g}): the predictive spread is too wide") in check.message.split("; ")


def _starved(obs, drawn_per_test=3):
    """``obs`` with only the first few drawn markers of each test: no fold can fit."""
    keep = ~obs.drawn
    for t in np.unique(obs.test_index):
        keep[np.flatnonzero(obs.drawn & (obs.test_index == t))[:drawn_per_test]] = True
    return obs.subset(keep)


def test_the_scheme_check_names_each_fold_by_its_tests_label_for_every_law():
    from pipeline.analysis.comparison import LawFit
    from pipeline.analysis.heldout import validate_scheme
    from pipeline.model.laws import make_law

    obs = _starved(OBS)
    estimate = dict(dataclasses.asdict(SPEC.params), sigma=Layout().sigma, p_misread=0.01, p_lost=0.01)
    pooled = FitResult("robust", "ok", "", "dm", SPEC.dip_deg, estimate=estimate, z_l=SPEC.params.z_l)
    law = make_law("one_zone")
    one_zone = LawFit("one_zone", "ok", "", loglik=-100.0, preferred=True,
                      estimate=dict(zip(law.names, [1.3, 0.8]), sigma=0.25, p_misread=0.02, p_lost=0.01))
    labels = ["R1", "R2", "R3"]
    sv = validate_scheme(obs, pooled, [one_zone], lambda _: SPEC.params.z_l, "k", labels=labels)
    assert [c.model for c in sv.checks] == ["two_zone", "one_zone"]
    for check in sv.checks:
        assert check.status == "failed"
        assert re.findall(r"(?:^|; )(\w+) left out: fit failed: too few drawn markers", check.message) == labels
    # z_L estimated in each fold while the pooled fit had it given (one test recording it): the
    # fold profiles cold and fails for want of markers, not with a KeyError for want of warm levels
    (estimated,) = validate_scheme(obs, pooled, [], lambda _: None, "k", labels=labels).checks
    assert estimated.status == "failed" and "Error" not in estimated.message
    assert re.findall(r"(?:^|; )(\w+) left out: fit failed: no z_L in the markers' range gave a fit; too few",
                      estimated.message) == labels
