"""Maximum likelihood with censoring: both zones and the scatter sigma at once.

ln(observed discharge) = ln Q0(x, z; theta) + N(0, sigma**2), observed only as the
interval of the marker's draw step (or, for an undrawn marker, as exceeding all that was
drawn): ``stats.censored``. theta = (alpha, beta, alpha1, beta1, f) and sigma are fitted
as logs with BFGS, preconditioned by the observed information at the start, from the
paper fit's estimates when that succeeded; an estimate outside generous bounds is a
failure. The status follows the checks of ``fits.status``. Standard errors come from the inverse of the observed information (the
Hessian of -ln L, by central differences of the analytic gradient).
"""

from __future__ import annotations

import time

import numpy as np

from pipeline.model.fits.observations import MarkerObservations
from pipeline.model.fits.optimise import central_hessian, preconditioned_bfgs
from pipeline.model.fits.result import (
    FLOW_PARAMETERS,
    PLAUSIBLE,
    FitResult,
    failed,
    log_scale_intervals,
    too_few_markers,
    zone_correlations,
)
from pipeline.model.fits.status import pinned, run_checks, status_of
from pipeline.model.stats.censored import censored_normal_loglik
from pipeline.model.theory import TwoZoneParams
from pipeline.model.theory.sensitivity import log_discharge_gradient

NAMES = (*FLOW_PARAMETERS, "sigma")
_LOWER, _UPPER = np.log([PLAUSIBLE[k] for k in NAMES]).T
DEFAULT_START = dict(alpha=1.0, beta=1.0, alpha1=0.5, beta1=1.0, f=2.0, sigma=0.3)


def negative_loglik(log_theta, obs: MarkerObservations, z_l: float):
    """-ln L and its gradient with respect to the log parameters (NAMES order)."""
    if not np.all((log_theta > _LOWER) & (log_theta < _UPPER)):
        return 1e300, np.zeros(6)  # outside the plausible box: a wall the line search backs off
    theta = np.exp(log_theta)
    p = TwoZoneParams(*theta[:5], z_l=z_l, dip_deg=obs.dip_deg)
    with np.errstate(all="ignore"):
        mu, g = log_discharge_gradient(obs.x, obs.z, p)
        ll, d_mu, d_ln_sigma = censored_normal_loglik(mu, theta[5], obs.ln_lo, obs.ln_hi)
    used = d_mu != 0.0  # far-off markers: certain, and their gradient may have overflowed
    grad = np.empty(6)
    grad[:5] = (d_mu[used] @ g[used]) * theta[:5]
    grad[5] = d_ln_sigma
    if not (np.isfinite(ll) and np.all(np.isfinite(grad))):
        return 1e300, np.zeros(6)  # outside the region where the model is representable
    return -ll, -grad


def _hessian(log_theta, obs, z_l):
    return central_hessian(lambda x: negative_loglik(x, obs, z_l)[1], log_theta)


_RESTARTS = 4


def fit_censored(obs: MarkerObservations, z_l: float, *, start: dict | None = None,
                 z_l_source: str = "given") -> FitResult:
    """Fit both zones and sigma by censored maximum likelihood; failures are returned."""
    t0 = time.perf_counter()
    counts = dict(n_tests=obs.n_tests, n_markers=obs.x.size, n_drawn=int(obs.drawn.sum()))
    problem = too_few_markers(obs, z_l)
    if problem:
        res = failed("censored", problem, obs.unit, obs.dip_deg, **counts)
        res.z_l, res.z_l_source = z_l, z_l_source
        return res
    values = {**DEFAULT_START, **{k: v for k, v in (start or {}).items() if np.isfinite(v) and v > 0}}
    x0 = np.clip(np.log([values[k] for k in NAMES]), _LOWER + 1e-3, _UPPER - 1e-3)
    sol, n_eval = None, 0
    for _ in range(_RESTARTS):  # a restart re-measures the curvature where the last run stopped
        sol = preconditioned_bfgs(negative_loglik, x0, _hessian(x0, obs, z_l), args=(obs, z_l))
        n_eval += int(sol.nfev)
        if sol.success:
            break
        x0 = sol.x
    hess = _hessian(sol.x, obs, z_l)
    try:
        eig = np.linalg.eigvalsh(hess)
        cov = np.linalg.inv(hess) if eig.min() > 0 else np.full_like(hess, np.nan)
    except np.linalg.LinAlgError:
        cov = np.full_like(hess, np.nan)
    est, se, lo, hi = log_scale_intervals(NAMES, sol.x, cov)
    free = ~pinned(sol.x, sol.jac, _LOWER, _UPPER)
    checks = run_checks(grad=sol.jac[free], hess=hess[np.ix_(free, free)], estimate=est, start=DEFAULT_START)
    if "converged" in checks:  # a failed fit carries no estimates (stored as NULL)
        res = failed("censored", f"did not converge: {checks['converged']}", obs.unit, obs.dip_deg, **counts)
        res.z_l, res.z_l_source = z_l, z_l_source
        res.objective, res.n_evaluations, res.seconds = float(sol.fun), n_eval, time.perf_counter() - t0
        return res
    status, message = status_of(checks)
    r_a, r_b = zone_correlations(obs, est, z_l)
    return FitResult(
        "censored", status, message, obs.unit, obs.dip_deg,
        z_l=z_l, z_l_source=z_l_source, estimate=est, se=se, ci_low=lo, ci_high=hi,
        r_a=r_a, r_b=r_b,
        objective=float(sol.fun), n_evaluations=n_eval, seconds=time.perf_counter() - t0, **counts,
        checks_failed=tuple(checks),
    )
