"""Log-likelihood of interval- and right-censored normal observations, with derivatives.

A drawn marker's ln discharge lies in (lo, hi] (its step's cumulative masses); an undrawn
marker's exceeds lo (everything drawn: hi = +inf); a marker of step 1 has lo = -inf.
With y ~ N(mu, sigma**2) the contribution is ln(Phi(b) - Phi(a)), a = (lo - mu)/sigma,
b = (hi - mu)/sigma, computed without cancellation: for an interval above the mean the
identity Phi(b) - Phi(a) = Phi(-a) - Phi(-b) moves it to the lower tail.
"""

from __future__ import annotations

import numpy as np
from scipy.special import log_ndtr

_LN_SQRT_2PI = 0.5 * np.log(2.0 * np.pi)


def log_pdf(t):
    with np.errstate(invalid="ignore", over="ignore"):
        return np.where(np.isfinite(t), -0.5 * t * t - _LN_SQRT_2PI, -np.inf)


def log_interval_probability(a, b) -> np.ndarray:
    """ln(Phi(b) - Phi(a)) for a < b (either may be infinite), stable in both tails."""
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    with np.errstate(invalid="ignore"):  # -inf + inf: the whole line, no flip needed
        flip = (a + b) > 0.0  # interval above the mean: use the lower tail of -x
    lo = np.where(flip, -b, a)
    hi = np.where(flip, -a, b)
    ln_hi = log_ndtr(hi)
    ln_lo = log_ndtr(lo)
    with np.errstate(divide="ignore"):
        return ln_hi + np.log1p(-np.exp(ln_lo - ln_hi))


def censored_normal_loglik(mu, sigma: float, lo, hi):
    """Total log-likelihood and its derivatives for interval-censored normal data.

    Parameters
    ----------
    mu : model means (here ln Q0) per observation.
    sigma : common scatter, > 0 (same units as mu).
    lo, hi : censoring bounds per observation (lo may be -inf, hi may be +inf).

    Returns
    -------
    (loglik, d loglik / d mu per observation, d loglik / d ln sigma)
    """
    mu = np.asarray(mu, float)
    a = (np.asarray(lo, float) - mu) / sigma
    b = (np.asarray(hi, float) - mu) / sigma
    ll = log_interval_probability(a, b)
    # d/d mu ln(Phi(b) - Phi(a)) = (phi(a) - phi(b)) / (sigma (Phi(b) - Phi(a)))
    ra = np.exp(log_pdf(a) - ll)
    rb = np.exp(log_pdf(b) - ll)
    d_mu = (ra - rb) / sigma
    with np.errstate(invalid="ignore"):
        # d/d ln sigma = (a phi(a) - b phi(b)) / (Phi(b) - Phi(a)); t phi(t) -> 0 at infinity
        ta = np.where(np.isfinite(a), a * ra, 0.0)
        tb = np.where(np.isfinite(b), b * rb, 0.0)
    d_ln_sigma = float(np.sum(ta - tb))
    return float(np.sum(ll)), d_mu, d_ln_sigma
