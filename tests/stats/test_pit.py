"""Randomized PITs of censored marker records (pipeline.model.stats.pit)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import kstest, norm

from pipeline.analysis.heldout import Predictor, marker_pits, uniforms_for
from pipeline.model.stats.pit import pit_summary, randomized_pit, record_cdf_bounds
from pipeline.model.synthetic import Layout, contaminate_observations, simulated_observations, table1_schemes
from pipeline.model.theory import log_discharge

SPEC = table1_schemes()[0]


def true_predictor(p_m=0.0, p_l=0.0):
    params = SPEC.params
    return Predictor("two_zone", lambda x, z: log_discharge(x, z, params), Layout().sigma, p_m, p_l)


@pytest.mark.parametrize("seeds", [[11, 12, 13], [21, 22, 23]])
def test_pit_under_the_true_parameters_is_uniform(seeds):
    obs = simulated_observations(SPEC, Layout(), seeds)
    pit, residual, log_prob = marker_pits(obs, true_predictor(), uniforms_for(f"test-{seeds}", obs.x.size))
    assert np.all((pit >= 0) & (pit <= 1)) and np.all(np.isfinite(residual))
    s = pit_summary(pit, log_prob)
    assert s["ks_p_value"] > 0.01  # the reference: U(0, 1) itself
    assert 0.88 <= s["coverage_90"] <= 0.92  # 3 SE of a binomial share at n ~ 2200
    assert kstest(residual, "norm").pvalue > 0.01
    # a wrong sigma is seen: the PITs pile up in the tails
    wrong = Predictor("two_zone", true_predictor().mu, 0.04)  # a third of the true sigma
    pit_w, _, lp_w = marker_pits(obs, wrong, uniforms_for(f"test-{seeds}", obs.x.size))
    bad = pit_summary(pit_w, lp_w)
    assert bad["ks_p_value"] < 1e-4 and bad["coverage_90"] < 0.85, bad


def test_pit_of_contaminated_records_is_uniform_with_the_contamination_terms():
    obs = contaminate_observations(simulated_observations(SPEC, Layout(), [31, 32, 33]), 0.05, 0.08, seed=7)
    v = uniforms_for("contaminated", obs.x.size)
    with_terms = pit_summary(*marker_pits(obs, true_predictor(0.05, 0.08), v)[::2])
    without = pit_summary(*marker_pits(obs, true_predictor(), v)[::2])
    assert with_terms["ks_p_value"] > 0.01
    assert without["ks_p_value"] < 1e-4  # misread and lost records are far in the tails of the clean model
    assert with_terms["log_score"] > without["log_score"]


finite = st.floats(-30, 30)


@settings(max_examples=200, deadline=None)
@given(mu=finite, sigma=st.floats(0.01, 3), c=st.lists(st.floats(-30, 30), min_size=1, max_size=6, unique=True),
       pick=st.integers(0, 6), p_m=st.floats(0, 0.4), p_l=st.floats(0, 0.4), v=st.floats(0, 1))
def test_pit_lies_in_its_records_interval_and_the_complements_agree(mu, sigma, c, pick, p_m, p_l, v):
    cum = np.sort(np.array(c))
    k = min(pick, cum.size)  # 0: undrawn
    lo = -np.inf if k == 1 else (cum[-1] if k == 0 else cum[k - 2])
    hi = np.inf if k == 0 else cum[k - 1]
    b = record_cdf_bounds(np.array([mu]), sigma, np.array([lo]), np.array([hi]), np.array([cum[-1]]),
                          np.array([k]), np.array([cum.size]), p_m, p_l)
    g_lo, g_hi, s_lo, s_hi = (x[0] for x in b)
    assert -1e-12 <= g_lo <= g_hi + 1e-12 <= 1 + 2e-12
    assert g_lo + s_lo == pytest.approx(1.0, abs=1e-9) and g_hi + s_hi == pytest.approx(1.0, abs=1e-9)
    pit, residual = randomized_pit(b, np.array([v]))
    assert g_lo - 1e-9 <= pit[0] <= g_hi + 1e-9
    if 1e-300 < pit[0] < 1 - 1e-12:
        assert norm.cdf(residual[0]) == pytest.approx(pit[0], abs=1e-9)
    if p_m == 0 and p_l == 0 and k > 0:  # the CDF of ln discharge at the step's ends (scipy's normal CDF)
        assert g_hi == pytest.approx(norm.cdf((hi - mu) / sigma), abs=1e-12)
        assert g_lo == pytest.approx(norm.cdf((lo - mu) / sigma), abs=1e-12)


def test_the_outcomes_probabilities_add_up_to_one():
    cum = np.log(np.array([1.0, 2.0, 4.0, 8.0]))
    k = np.arange(5)  # 0 undrawn, 1..4 drawn
    lo = np.array([cum[-1], -np.inf, cum[0], cum[1], cum[2]])
    hi = np.array([np.inf, *cum])
    g_lo, g_hi, _, _ = record_cdf_bounds(np.full(5, 1.2), 0.7, lo, hi, np.full(5, cum[-1]), k, np.full(5, 4),
                                         0.1, 0.2)
    assert np.sum(g_hi - g_lo) == pytest.approx(1.0, abs=1e-12)
    assert g_lo[1] == 0.0 and g_hi[0] == 1.0


def test_pit_summary_of_nothing_and_of_a_few_known_pits():
    """Every key in both forms (the store and the report read them by name); the central
    interval's ends 0.05 and 0.95 themselves count as covered."""
    keys = {"n", "coverage_90", "log_score", "ks_statistic", "ks_p_value"}
    empty = pit_summary(np.zeros(0), np.zeros(0))
    assert set(empty) == keys and empty["n"] == 0
    assert all(np.isnan(empty[k]) for k in keys - {"n"})
    pit = np.array([0.05, 0.95, 0.5, 0.01])
    s = pit_summary(pit, np.log([0.5, 0.25, 0.5, 0.25]))
    assert set(s) == keys and s["n"] == 4
    assert s["coverage_90"] == 0.75 and s["log_score"] == pytest.approx(np.log(0.5 * 0.25) / 2)
    ks = kstest(pit, "uniform")
    assert (s["ks_statistic"], s["ks_p_value"]) == (ks.statistic, ks.pvalue)
    assert pit_summary([0.5], [0.0])["n"] == 1  # one PIT is summarised, not taken for none


def test_a_far_upper_tail_record_keeps_a_finite_residual():
    """An undrawn marker predicted drawn almost surely (mu 10 sigma below the total): its PIT
    rounds to 1, its residual comes from the complement and stays finite (about +10)."""
    bounds = record_cdf_bounds([-10.0], 1.0, [0.0], [np.inf], [0.0], [0], [3])
    pit, residual = randomized_pit(bounds, [0.5])
    assert pit[0] == pytest.approx(1.0) and np.isfinite(residual[0]) and 9.5 < residual[0] < 11.0
    # a record in the lower tail, read directly
    pit, residual = randomized_pit(record_cdf_bounds([10.0], 1.0, [-np.inf], [0.0], [0.0], [1], [3]), [0.5])
    assert residual[0] == pytest.approx(norm.ppf(pit[0])) and residual[0] < -9.5


def test_the_predictive_functions_default_to_no_contamination():
    from pipeline.model.stats.contaminated import contaminated_loglik
    from pipeline.model.stats.pit import log_predictive

    args = (np.array([0.2, 1.5]), 0.6, np.array([-np.inf, 1.0]), np.array([0.0, np.inf]), np.array([1.0, 1.0]),
            np.array([3, 3]))
    bounds = record_cdf_bounds(args[0], args[1], args[2], args[3], args[4], np.array([1, 0]), args[5])
    for got, want in zip(bounds, record_cdf_bounds(args[0], args[1], args[2], args[3], args[4], np.array([1, 0]),
                                                   args[5], 0.0, 0.0)):
        np.testing.assert_array_equal(got, want)
    per_marker = log_predictive(*args)
    assert per_marker.shape == (2,)
    np.testing.assert_array_equal(per_marker, contaminated_loglik(*args, 0.0, 0.0, per_marker=True)[0])
    assert per_marker[0] == pytest.approx(np.log(norm.cdf((0.0 - 0.2) / 0.6)))  # drawn in step 1: below c_1 = 0
