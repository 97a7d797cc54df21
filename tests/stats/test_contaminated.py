"""The contaminated censored likelihood: reduces to ``censored``, analytic derivatives, posteriors."""

import numpy as np
import pytest

from pipeline.model.stats.censored import censored_normal_loglik
from pipeline.model.stats.contaminated import contaminated_loglik, expected_step_interval, marker_posteriors

RNG = np.random.default_rng(4)
N = 60
CUM = np.log(np.arange(1, 11) * 0.5)  # ten steps, ln cumulative discharge
STEP = RNG.integers(0, 11, N)  # 0: undrawn
LO = np.where(STEP > 1, CUM[np.maximum(STEP - 2, 0)], -np.inf)
LO = np.where(STEP == 0, CUM[-1], LO)
HI = np.where(STEP > 0, CUM[np.maximum(STEP - 1, 0)], np.inf)
TOTAL = np.full(N, CUM[-1])
K = np.full(N, 10.0)
MU = RNG.normal(0.3, 0.8, N)


def test_without_contamination_it_is_the_censored_likelihood():
    ll, d_mu, d_ls, _, _ = contaminated_loglik(MU, 0.3, LO, HI, TOTAL, K, 0.0, 0.0)
    ref, ref_mu, ref_ls = censored_normal_loglik(MU, 0.3, LO, HI)
    assert ll == pytest.approx(ref, rel=1e-12)
    np.testing.assert_allclose(d_mu, ref_mu, rtol=1e-9, atol=1e-12)
    assert d_ls == pytest.approx(ref_ls, rel=1e-9)


@pytest.mark.parametrize("p_m, p_l", [(0.02, 0.05), (0.3, 0.001), (1e-9, 0.4)])
def test_analytic_derivatives_match_central_differences(p_m, p_l):
    def ll(mu=MU, ln_sigma=np.log(0.3), pm=p_m, pl=p_l):
        return contaminated_loglik(mu, np.exp(ln_sigma), LO, HI, TOTAL, K, pm, pl)[0]

    _, d_mu, d_ls, d_pm, d_pl = contaminated_loglik(MU, 0.3, LO, HI, TOTAL, K, p_m, p_l)
    h = 1e-6
    for i in (0, 7, 33):
        e = np.zeros(N)
        e[i] = h
        assert d_mu[i] == pytest.approx((ll(mu=MU + e) - ll(mu=MU - e)) / (2 * h), rel=1e-5, abs=1e-7)
    assert d_ls == pytest.approx((ll(ln_sigma=np.log(0.3) + h) - ll(ln_sigma=np.log(0.3) - h)) / (2 * h), rel=1e-5)
    hp = 1e-4 * p_m
    assert d_pm == pytest.approx((ll(pm=p_m + hp) - ll(pm=p_m - hp)) / (2 * hp), rel=1e-4, abs=1e-5)
    assert d_pl == pytest.approx((ll(pl=p_l + 1e-7) - ll(pl=p_l - 1e-7)) / 2e-7, rel=1e-4, abs=1e-5)


def test_a_marker_far_from_its_recorded_step_is_called_misread():
    # predicted deep in step 9, recorded in step 1; another recorded where predicted
    lo, hi = np.array([-np.inf, CUM[7]]), np.array([CUM[0], CUM[8]])
    mu = np.array([CUM[8] - 0.05, CUM[8] - 0.05])
    post_m, post_l = marker_posteriors(mu, 0.05, lo, hi, np.full(2, CUM[-1]), np.full(2, 10.0), 0.02, 0.05)
    assert post_m[0] > 0.99 and post_m[1] < 0.01
    assert np.all(post_l == 0)  # both drawn: "lost" does not apply


def test_an_undrawn_marker_predicted_early_is_called_lost():
    mu = np.array([CUM[1], CUM[-1] + 2.0])  # expected in step 2; expected far beyond the draw
    post_m, post_l = marker_posteriors(mu, 0.1, np.full(2, CUM[-1]), np.full(2, np.inf), np.full(2, CUM[-1]),
                                       np.full(2, 10.0), 0.02, 0.05)
    assert post_l[0] > 0.99 and post_l[1] < 0.01 and np.all(post_m == 0)


def test_the_expected_step_interval_brackets_the_central_90_percent():
    low, high = expected_step_interval(np.array([CUM[4] - 0.1, CUM[-1] + 1.0]), 0.02, CUM)
    assert (low[0], high[0]) == (5, 5)  # inside step 5
    assert (low[1], high[1]) == (0, 0)  # beyond the last step: expected undrawn
    wide_low, wide_high = expected_step_interval(np.array([CUM[4]]), 0.2, CUM)
    assert wide_low[0] < 5 < wide_high[0]


def test_the_suspect_posteriors_are_bayes_rule_over_the_generative_process():
    """Brute force: every latent outcome of one marker (drawn in step s, or undrawn; then lost,
    misread into any step j, or recorded as it was), its probability from scipy's normal CDF,
    and the record it produces; the posterior of misread/lost given each possible record."""
    from scipy.stats import norm

    mu, sigma, p_m, p_l = 0.4, 0.6, 0.2, 0.15
    cum = np.log([0.8, 1.3, 2.0, 3.1])  # ln cumulative discharge after steps 1..4
    k = cum.size
    edges = np.concatenate([[-np.inf], cum, [np.inf]])
    latent = np.diff(norm.cdf((edges - mu) / sigma))  # drawn in step 1..K, then undrawn
    joint = {}  # (record, kind) -> probability; record 0 = undrawn
    for s in range(1, k + 2):
        prob = latent[s - 1]
        if s == k + 1:  # never drawn: recorded undrawn
            joint[(0, "clean")] = joint.get((0, "clean"), 0.0) + prob
            continue
        joint[(0, "lost")] = joint.get((0, "lost"), 0.0) + prob * p_l
        for j in range(1, k + 1):
            joint[(j, "misread")] = joint.get((j, "misread"), 0.0) + prob * (1 - p_l) * p_m / k
        joint[(s, "clean")] = joint.get((s, "clean"), 0.0) + prob * (1 - p_l) * (1 - p_m)

    def posterior(record, kind):
        total = sum(v for (r, _), v in joint.items() if r == record)
        return joint.get((record, kind), 0.0) / total

    lo = np.array([-np.inf, *cum[:-1], cum[-1]])  # records: steps 1..4, then undrawn
    hi = np.array([*cum, np.inf])
    post_m, post_l = marker_posteriors(np.full(k + 1, mu), sigma, lo, hi, np.full(k + 1, cum[-1]),
                                       np.full(k + 1, k), p_m, p_l)
    for r in range(1, k + 1):
        assert post_m[r - 1] == pytest.approx(posterior(r, "misread"), rel=1e-12)
        assert post_l[r - 1] == 0.0
    assert post_l[k] == pytest.approx(posterior(0, "lost"), rel=1e-12) and post_m[k] == 0.0


def test_a_marker_expected_in_the_last_step_is_expected_there_not_undrawn():
    low, high = expected_step_interval(np.log(2.5), 1e-3, np.log([1.0, 2.0, 3.0]))
    assert (int(low), int(high)) == (3, 3)
    low, high = expected_step_interval(np.log(4.0), 1e-3, np.log([1.0, 2.0, 3.0]))
    assert (int(low), int(high)) == (0, 0)  # beyond the last step: expected undrawn
