"""Expected (Fisher) information of the default fit's likelihood for a planned test.

A marker at (x, z) has ln discharge y ~ N(mu, sigma**2), mu = ln Q0(x, z; theta). A test
drawn in K steps with cumulative discharges C_1 < ... < C_K records one of K + 1
outcomes: "drawn in step k" (y in (ln C_{k-1}, ln C_k], ln C_0 = -inf) or "undrawn"
(y > ln C_K). With P_k the clean probabilities and D = Phi((ln C_K - mu)/sigma), the
default (``robust``) likelihood's outcome probabilities are (``stats.contaminated``)::

    drawn in step k:  p_k = (1 - p_l) [(1 - p_m) P_k + p_m D / K]
    undrawn:          p_0 = 1 - (1 - p_l) D

The expected information of one marker is I = sum_k (dp_k)(dp_k)^T / p_k over its
outcomes (docs/design.md, Eq. D2), here first in the natural coordinates (mu, ln sigma,
p_m, p_l) and then carried to the fit's coordinates by the chain rule: d mu / d ln theta_j
= theta_j d ln Q0 / d theta_j (``theory.sensitivity``, closed form). The fit's
coordinates are those of its standard errors: (ln alpha, ln beta, ln alpha1, ln beta1,
ln f, ln sigma), plus p_m and p_l when they sit inside (0, 0.5); a p on its constraint
p = 0 is held there, as the fit holds it (its other uncertainties are then conditional on
it). Markers of identical repetitions add their information: R repetitions give R times
one test's. Lengths in the parameters' unit U, discharges in U**2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from pipeline.model.stats.censored import log_interval_probability, log_pdf
from pipeline.model.theory import TwoZoneParams
from pipeline.model.theory.sensitivity import log_discharge_gradient

FLOW = ("alpha", "beta", "alpha1", "beta1", "f")
LOG_PARAMETERS = (*FLOW, "sigma")  # fitted as logs: their SE is value * SE(ln value)
CONTAMINATION = ("p_misread", "p_lost")
ACTIVE_P = 1e-6  # as fits.robust: a p below this sits on its constraint p >= 0
CERTAIN_SD = 12.0  # Phi(-12) ~ 2e-33: an outcome this far off carries no information


@dataclass(frozen=True)
class ModelPoint:
    """The parameters the information is evaluated at (lengths in ``unit``)."""

    params: TwoZoneParams
    sigma: float  # scatter of ln discharge
    p_misread: float = 0.0
    p_lost: float = 0.0
    unit: str = "dm"

    @property
    def names(self) -> tuple[str, ...]:
        """The free parameters, in the order of the information's rows."""
        free = tuple(k for k in CONTAMINATION if getattr(self, k) > ACTIVE_P)
        return (*LOG_PARAMETERS, *free)

    def value(self, name: str) -> float:
        if name == "sigma":
            return self.sigma
        if name in CONTAMINATION:
            return getattr(self, name)
        return getattr(self.params, name)


def _natural_scores(mu, sigma, ln_cum, p_m, p_l):
    """Per marker and outcome: sqrt(p_k) times d ln p_k / d (mu, ln sigma, p_m, p_l).

    ``mu`` (n,), ``ln_cum`` (K,) ascending. Returns (n, K + 1, 4): outcome K is undrawn.
    Summing s s^T over outcomes gives the marker's information (Eq. D2), and dividing by
    sqrt(p) avoids forming 1/p for outcomes that cannot happen.
    """
    mu = np.asarray(mu, float)[:, None]
    k = ln_cum.size
    a = (np.concatenate([[-np.inf], ln_cum[:-1]])[None, :] - mu) / sigma  # lower ends of the K steps
    b = (ln_cum[None, :] - mu) / sigma  # upper ends
    ln_p = log_interval_probability(a, b)  # clean P_k, (n, K)
    t = (ln_cum[-1] - mu[:, 0]) / sigma
    with np.errstate(over="ignore", under="ignore", invalid="ignore", divide="ignore"):
        p_clean = np.exp(ln_p)
        ra, rb = np.exp(log_pdf(a) - ln_p), np.exp(log_pdf(b) - ln_p)  # phi / P, finite
        ta = np.where(np.isfinite(a), a * ra, 0.0)
        tb = np.where(np.isfinite(b), b * rb, 0.0)
        dp_mu = np.where(p_clean > 0, p_clean * (ra - rb) / sigma, 0.0)  # d P_k / d mu
        dp_ls = np.where(p_clean > 0, p_clean * (ta - tb), 0.0)  # d P_k / d ln sigma
    big_d = ndtr(t)  # D, (n,)
    phi_t = np.exp(log_pdf(t))
    dd_mu = -phi_t / sigma
    dd_ls = np.where(np.isfinite(t), -t * phi_t, 0.0)
    n = mu.shape[0]
    p = np.empty((n, k + 1))
    dp = np.zeros((n, k + 1, 4))
    # drawn in step k: (1 - p_l) [(1 - p_m) P_k + p_m D / K]
    p[:, :k] = (1 - p_l) * ((1 - p_m) * p_clean + p_m * big_d[:, None] / k)
    dp[:, :k, 0] = (1 - p_l) * ((1 - p_m) * dp_mu + p_m * dd_mu[:, None] / k)
    dp[:, :k, 1] = (1 - p_l) * ((1 - p_m) * dp_ls + p_m * dd_ls[:, None] / k)
    dp[:, :k, 2] = (1 - p_l) * (big_d[:, None] / k - p_clean)
    dp[:, :k, 3] = -((1 - p_m) * p_clean + p_m * big_d[:, None] / k)
    # undrawn: 1 - (1 - p_l) D; written as Phi(-t) + p_l D so a likely undrawn keeps its digits
    p[:, k] = ndtr(-t) + p_l * big_d
    dp[:, k, 0] = -(1 - p_l) * dd_mu
    dp[:, k, 1] = -(1 - p_l) * dd_ls
    dp[:, k, 3] = big_d
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where((p > 1e-300)[..., None], dp / np.sqrt(np.where(p > 0, p, 1.0))[..., None], 0.0)
    return s


def marker_information(x, z, ln_cum, point: ModelPoint) -> np.ndarray:
    """Expected information of each marker of one test, shape (n, P, P), P = len(point.names).

    ``x``, ``z``: marker positions [U] (z > 0); ``ln_cum``: ln of the test's cumulative
    discharge after each step [ln U**2], ascending.
    """
    x, z = (np.ravel(np.asarray(v, float)) for v in (x, z))
    ln_cum = np.asarray(ln_cum, float)
    names = point.names
    out = np.zeros((x.size, len(names), len(names)))
    with np.errstate(all="ignore"):
        mu, grad = log_discharge_gradient(x, z, point.params)
        # a marker CERTAIN_SD sigmas beyond all that is drawn is undrawn for sure: nothing to learn
        live = np.isfinite(mu) & ((ln_cum[-1] - mu) / point.sigma > -CERTAIN_SD) if ln_cum.size else mu < np.inf
        if point.p_lost > ACTIVE_P:  # ... unless it may be drawn and lost: it tells p_lost
            live = np.isfinite(mu)
        mu, grad = mu[live], grad[live]
        s = _natural_scores(mu, point.sigma, ln_cum, point.p_misread, point.p_lost)  # (n, K+1, 4)
    # Jacobian of (mu, ln sigma, p_m, p_l) with respect to the fit's coordinates (Eq. D3)
    jac = np.zeros((mu.size, 4, len(names)))
    theta = np.array([getattr(point.params, k) for k in FLOW])
    jac[:, 0, :5] = grad * theta
    jac[:, 1, 5] = 1.0
    for j, name in enumerate(names[6:], start=6):
        jac[:, 2 + CONTAMINATION.index(name), j] = 1.0
    scores = np.einsum("nkc,ncp->nkp", s, jac)
    info = np.einsum("nkp,nkq->npq", scores, scores)
    # a far-off marker is certain (no information); its gradient may have overflowed
    bad = ~np.all(np.isfinite(info), axis=(1, 2))
    info[bad] = 0.0
    out[live] = info
    return out


@dataclass(frozen=True)
class TestPlan:
    """One test's markers and draw schedule, repeated ``repetitions`` times (lengths [U])."""

    __test__ = False  # not a pytest test class

    x: np.ndarray
    z: np.ndarray
    ln_cum: np.ndarray  # ln cumulative discharge after each step [ln U**2]
    repetitions: int = 1


def information(plans, point: ModelPoint) -> np.ndarray:
    """Total expected information of the pooled fit over ``plans`` (each repeated), (P, P)."""
    total = np.zeros((len(point.names),) * 2)
    for plan in plans:
        total += plan.repetitions * marker_information(plan.x, plan.z, plan.ln_cum, point).sum(axis=0)
    return 0.5 * (total + total.T)


@dataclass(frozen=True)
class Precision:
    """Predicted standard errors (in the parameters' own units) and correlations."""

    names: tuple[str, ...]
    estimate: dict
    se: dict
    rel_se: dict  # se / estimate
    correlation: np.ndarray  # in the fit's coordinates (ln theta, ln sigma, p)
    identified: bool  # False: the information is singular (some parameter not identified)


def precision(info: np.ndarray, point: ModelPoint) -> Precision:
    """Predicted SEs from the inverse information: the delta method for log parameters,
    se = value * sqrt([I^-1]_jj), as ``fits.result.log_scale_intervals`` does (Eq. D4)."""
    names = point.names
    eig = np.linalg.eigvalsh(info) if info.size else np.zeros(0)
    ok = eig.size > 0 and eig.min() > 1e-12 * max(eig.max(), 1e-300)
    cov = np.linalg.inv(info) if ok else np.full_like(info, np.nan)
    sd = np.sqrt(np.where(np.diag(cov) > 0, np.diag(cov), np.nan))
    corr = cov / np.outer(sd, sd)
    est, se, rel = {}, {}, {}
    for j, name in enumerate(names):
        v = point.value(name)
        est[name] = v
        se[name] = float(v * sd[j]) if name in LOG_PARAMETERS else float(sd[j])
        rel[name] = float(sd[j]) if name in LOG_PARAMETERS else float(sd[j] / v)
    return Precision(names, est, se, rel, corr, bool(ok))


def predict(plans, point: ModelPoint) -> Precision:
    """Predicted precision of the default fit pooled over ``plans``."""
    return precision(information(plans, point), point)
