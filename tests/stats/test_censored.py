import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import norm

from pipeline.model.stats.censored import censored_normal_loglik, log_interval_probability


@given(a=st.floats(-40, 40), width=st.floats(1e-6, 80))
def test_interval_probability_matches_scipy_where_scipy_is_accurate(a, width):
    b = a + width
    got = float(log_interval_probability(a, b))
    with np.errstate(divide="ignore"):
        exact = np.log(norm.sf(a) - norm.sf(b)) if a > 0 else np.log(norm.cdf(b) - norm.cdf(a))
    if np.isfinite(exact) and exact > -700:
        assert got == pytest.approx(exact, rel=1e-8, abs=1e-10)
    assert np.isfinite(got)  # finite far in the tails, where scipy's difference underflows


def test_infinite_bounds():
    assert float(log_interval_probability(-np.inf, 0.0)) == pytest.approx(np.log(0.5))
    assert float(log_interval_probability(1.0, np.inf)) == pytest.approx(np.log(norm.sf(1.0)))
    assert float(log_interval_probability(-np.inf, np.inf)) == 0.0


@settings(deadline=None)
@given(seed=st.integers(0, 2**31), sigma=st.floats(0.05, 2.0))
def test_derivatives_match_finite_differences(seed, sigma):
    rng = np.random.default_rng(seed)
    n = 12
    mu = rng.normal(0, 1, n)
    lo = rng.normal(0, 1, n)
    hi = lo + rng.uniform(0.01, 1, n)
    lo[0], hi[1] = -np.inf, np.inf
    ll, d_mu, d_ls = censored_normal_loglik(mu, sigma, lo, hi)
    h = 1e-6
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        fd = (censored_normal_loglik(mu + e, sigma, lo, hi)[0] - censored_normal_loglik(mu - e, sigma, lo, hi)[0]) / (2 * h)
        assert d_mu[i] == pytest.approx(fd, rel=1e-5, abs=1e-6)
    fd = (censored_normal_loglik(mu, sigma * np.exp(h), lo, hi)[0]
          - censored_normal_loglik(mu, sigma * np.exp(-h), lo, hi)[0]) / (2 * h)
    assert d_ls == pytest.approx(fd, rel=1e-5, abs=1e-6)
