"""Censored normal log-likelihood with two contamination terms of real lab records.

A drawn marker's recorded step may be unrelated to its discharge (a misread label,
probability p_m: then the step is uniform over the test's K steps), and a drawn marker
may be recorded as never drawn (lost in sorting, probability p_l). With y ~ N(mu, sigma**2)
the ln discharge, P_k = P(y in the recorded step's interval), D = P(y <= ln total drawn):

    drawn in step k:  (1 - p_l) [(1 - p_m) P_k + p_m D / K]
    undrawn:          (1 - D) + p_l D

which is ``stats.censored`` at p_m = p_l = 0. Everything is computed in log space.
"""

from __future__ import annotations

import numpy as np
from scipy.special import log_ndtr, ndtri

from pipeline.model.stats.censored import log_interval_probability, log_pdf


def _terms(mu, sigma, lo, hi, ln_total, drawn):
    a = (lo - mu) / sigma
    b = (hi - mu) / sigma
    t = (ln_total - mu) / sigma
    with np.errstate(invalid="ignore"):
        ln_p = np.where(drawn, log_interval_probability(a, b), -np.inf)  # ln P_k
    ln_d = log_ndtr(t)  # ln D
    ln_not_d = log_ndtr(-t)  # ln (1 - D)
    return a, b, t, ln_p, ln_d, ln_not_d


def contaminated_loglik(mu, sigma: float, lo, hi, ln_total, n_steps, p_m: float, p_l: float, *,
                        per_marker: bool = False):
    """Total log-likelihood and its derivatives.

    Parameters
    ----------
    mu : ln Q0 per marker [ln U**2].
    sigma : scatter of ln discharge, > 0.
    lo, hi : the recorded interval of ln discharge (hi = +inf: recorded undrawn).
    ln_total : ln of everything the marker's test drew [ln U**2].
    n_steps : the marker's test's number of steps K.
    p_m, p_l : misread and lost probabilities, in [0, 1).

    Returns
    -------
    (loglik, d/d mu per marker, d/d ln sigma, d/d p_m, d/d p_l): totals, or with
    ``per_marker`` every item per marker (for the outer product of the scores).
    """
    mu = np.asarray(mu, float)
    lo, hi, ln_total = (np.asarray(v, float) for v in (lo, hi, ln_total))
    drawn = np.isfinite(hi)
    a, b, t, ln_p, ln_d, ln_not_d = _terms(mu, sigma, lo, hi, ln_total, drawn)
    ln_k = np.log(np.asarray(n_steps, float))
    with np.errstate(divide="ignore"):
        ln_pm, ln_1pm = np.log(p_m), np.log1p(-p_m)
        ln_pl, ln_1pl = np.log(p_l), np.log1p(-p_l)
    # drawn: ln A = ln[(1 - p_m) P_k + p_m D / K]; w = the clean share of A
    clean = ln_1pm + ln_p
    misread = ln_pm + ln_d - ln_k
    ln_a = np.logaddexp(clean, misread)
    # undrawn: ln B = ln[(1 - D) + p_l D]
    ln_b = np.logaddexp(ln_not_d, ln_pl + ln_d)
    ll = np.where(drawn, ln_1pl + ln_a, ln_b)

    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        w = np.where(drawn, np.exp(clean - ln_a), 0.0)
        lpa, lpb, lpt = log_pdf(a), log_pdf(b), log_pdf(t)
        ra = np.exp(lpa - ln_p)  # phi(a) / P_k
        rb = np.exp(lpb - ln_p)
        rt = np.exp(lpt - ln_d)  # phi(t) / D
        ta = np.where(np.isfinite(a), a * ra, 0.0)
        tb = np.where(np.isfinite(b), b * rb, 0.0)
        tt = np.where(np.isfinite(t), t * rt, 0.0)
        # d ln P_k / d mu = (phi(a) - phi(b)) / (sigma P_k); d ln D / d mu = -phi(t) / (sigma D)
        dp_mu = np.where(w > 0, (ra - rb) / sigma, 0.0)
        dp_ls = np.where(w > 0, ta - tb, 0.0)
        # undrawn: d B = -(1 - p_l) dD, dD/d mu = -phi(t)/sigma, dD/d ln sigma = -t phi(t)
        g = np.exp(ln_1pl + lpt - ln_b)  # (1 - p_l) phi(t) / B
        d_mu = np.where(drawn, w * dp_mu - (1.0 - w) * rt / sigma, g / sigma)
        d_ls = np.where(drawn, w * dp_ls - (1.0 - w) * tt, np.where(np.isfinite(t), t * g, 0.0))
        # d ln A / d p_m = (D / K - P_k) / A
        d_pm = np.where(drawn, np.exp(ln_d - ln_k - ln_a) - np.exp(ln_p - ln_a), 0.0)
        d_pl = np.where(drawn, -1.0 / (1.0 - p_l), np.exp(ln_d - ln_b))
    if per_marker:
        return ll, d_mu, d_ls, d_pm, d_pl
    return (float(np.sum(ll)), d_mu, float(np.sum(d_ls)), float(np.sum(d_pm)), float(np.sum(d_pl)))


def marker_posteriors(mu, sigma: float, lo, hi, ln_total, n_steps, p_m: float, p_l: float):
    """Per marker: the posterior probability that its record is a misread step (drawn
    markers) and that it was drawn but lost (undrawn markers); 0 where it does not apply.

    misread: p_m D/K / [(1 - p_m) P_k + p_m D/K]; lost: p_l D / [(1 - D) + p_l D].
    """
    mu = np.asarray(mu, float)
    lo, hi, ln_total = (np.asarray(v, float) for v in (lo, hi, ln_total))
    drawn = np.isfinite(hi)
    _, _, _, ln_p, ln_d, ln_not_d = _terms(mu, sigma, lo, hi, ln_total, drawn)
    ln_k = np.log(np.asarray(n_steps, float))
    with np.errstate(divide="ignore", invalid="ignore"):
        misread = np.log(p_m) + ln_d - ln_k
        post_m = np.exp(misread - np.logaddexp(np.log1p(-p_m) + ln_p, misread))
        lost = np.log(p_l) + ln_d
        post_l = np.exp(lost - np.logaddexp(ln_not_d, lost))
    return np.where(drawn, np.nan_to_num(post_m), 0.0), np.where(drawn, 0.0, np.nan_to_num(post_l))


def expected_step_interval(mu, sigma: float, ln_cum, coverage: float = 0.9):
    """Steps (1-based) whose cumulative masses bracket the central ``coverage`` of the
    predictive distribution N(mu, sigma**2) of a marker's ln discharge.

    ``ln_cum``: the test's ln cumulative discharge after each step. A bound beyond the
    last step is returned as 0 (expected undrawn).
    """
    z = ndtri(0.5 + 0.5 * coverage)
    cum = np.asarray(ln_cum, float)
    mu = np.asarray(mu, float)
    low = np.searchsorted(cum, mu - z * sigma) + 1
    high = np.searchsorted(cum, mu + z * sigma) + 1
    return np.where(low > cum.size, 0, low), np.where(high > cum.size, 0, high)
