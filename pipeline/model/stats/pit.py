"""Randomized probability integral transforms (PIT) of censored marker records.

A marker's record is one of the ordered outcomes "drawn in step 1", ..., "drawn in step
K", "undrawn". Under the default likelihood (``stats.contaminated``; ``stats.censored`` at
p_m = p_l = 0) with y ~ N(mu, sigma**2) the ln discharge, c_k the ln cumulative quantity
after step k (c_0 = -inf, c_K = ln of all drawn) and D = Phi((c_K - mu)/sigma), the
predictive CDF of the record after outcome k is

    G_k = (1 - p_l) [(1 - p_m) Phi((c_k - mu)/sigma) + p_m D k/K],   G_undrawn = 1,

whose increments are exactly the likelihood's terms: G_k - G_(k-1) = (1 - p_l)[(1 - p_m)
P_k + p_m D/K], 1 - G_K = (1 - D) + p_l D. At p = 0, G_k is the CDF of ln discharge at the
end of step k: a drawn marker's PIT is uniform between the CDF at its step's start and
end, an undrawn marker's between the CDF at the total drawn and 1. The randomized PIT
u = G_lo + V (G_hi - G_lo), V ~ U(0, 1), is exactly uniform when the model is true, and
Phi^-1(u) is the randomized quantile residual (Dunn & Smyth 1996; docs/laws.md).
Upper-tail outcomes are computed from the complements 1 - G, so residuals keep their
precision in both tails. Pure numpy/scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr, ndtri
from scipy.stats import kstest

from pipeline.model.stats.censored import log_interval_probability
from pipeline.model.stats.contaminated import contaminated_loglik

COVERAGE_LOW, COVERAGE_HIGH = 0.05, 0.95  # a PIT inside: the central 90 % predictive interval covers the record


def record_cdf_bounds(mu, sigma: float, ln_lo, ln_hi, ln_total, step, n_steps, p_m: float = 0.0,
                      p_l: float = 0.0):
    """Per marker: the predictive CDF of its record just below and at its recorded outcome.

    Parameters (per marker unless scalar): mu, the predicted ln discharge [ln U**2]; sigma,
    the scatter of ln discharge; ln_lo, ln_hi, the recorded interval (ln_hi = +inf:
    undrawn); ln_total, ln of all the marker's test drew; step (1..K, 0 undrawn) and
    n_steps K of its test; p_m, p_l the contamination probabilities.

    Returns (g_lo, g_hi, s_lo, s_hi) with s = 1 - g computed without cancellation.
    """
    mu = np.asarray(mu, float)
    lo, hi, total = (np.asarray(v, float) for v in (ln_lo, ln_hi, ln_total))
    k = np.asarray(step, float)
    kk = np.asarray(n_steps, float)
    drawn = np.isfinite(hi)
    a, b, t = (lo - mu) / sigma, (hi - mu) / sigma, (total - mu) / sigma
    d = ndtr(t)
    keep = (1.0 - p_l) * (1.0 - p_m)
    mis = (1.0 - p_l) * p_m * d / kk  # misread share of one step
    with np.errstate(invalid="ignore", divide="ignore"):
        # D - Phi(c) for c below the total, from the stable interval probability
        d_minus_a = np.exp(log_interval_probability(a, t))
        d_minus_b = np.where(drawn, np.exp(log_interval_probability(np.where(drawn, np.minimum(b, t), t), t)), 0.0)
    not_drawn_share = ndtr(-t) + p_l * d  # 1 - (1 - p_l) D
    g_lo_d = keep * ndtr(a) + mis * (k - 1.0)
    g_hi_d = keep * ndtr(b) + mis * k
    s_lo_d = not_drawn_share + keep * d_minus_a + mis * (kk - k + 1.0)
    s_hi_d = not_drawn_share + keep * d_minus_b + mis * (kk - k)
    g_lo = np.where(drawn, g_lo_d, (1.0 - p_l) * d)
    g_hi = np.where(drawn, g_hi_d, 1.0)
    s_lo = np.where(drawn, s_lo_d, not_drawn_share)
    s_hi = np.where(drawn, s_hi_d, 0.0)
    return g_lo, g_hi, s_lo, s_hi


def randomized_pit(bounds, uniforms) -> tuple[np.ndarray, np.ndarray]:
    """(PIT u, randomized quantile residual Phi^-1(u)) from ``record_cdf_bounds`` and U(0, 1) draws.

    A record in the upper half is drawn on the complement, s = 1 - u, and its residual is
    -Phi^-1(s), so a far upper tail is not rounded to u = 1.
    """
    g_lo, g_hi, s_lo, s_hi = bounds
    v = np.asarray(uniforms, float)
    upper = g_lo + g_hi > 1.0
    u = g_lo + v * (g_hi - g_lo)
    s = s_hi + (1.0 - v) * (s_lo - s_hi)
    with np.errstate(divide="ignore"):
        residual = np.where(upper, -ndtri(s), ndtri(u))
    return np.where(upper, 1.0 - s, u), residual


def log_predictive(mu, sigma: float, ln_lo, ln_hi, ln_total, n_steps, p_m: float = 0.0,
                   p_l: float = 0.0) -> np.ndarray:
    """Per marker: ln of the predictive probability of its record (the likelihood term, log space)."""
    return contaminated_loglik(mu, sigma, ln_lo, ln_hi, ln_total, n_steps, p_m, p_l, per_marker=True)[0]


def pit_summary(pit, log_prob) -> dict:
    """coverage_90 (share of PITs in [0.05, 0.95]), log_score (mean ln predictive
    probability), the Kolmogorov-Smirnov statistic of the PITs against U(0, 1) and its p-value."""
    pit = np.asarray(pit, float)
    n = int(pit.size)
    if n == 0:
        return dict(n=0, coverage_90=np.nan, log_score=np.nan, ks_statistic=np.nan, ks_p_value=np.nan)
    ks = kstest(pit, "uniform")
    return dict(n=n, coverage_90=float(np.mean((pit >= COVERAGE_LOW) & (pit <= COVERAGE_HIGH))),
                log_score=float(np.mean(log_prob)), ks_statistic=float(ks.statistic), ks_p_value=float(ks.pvalue))
