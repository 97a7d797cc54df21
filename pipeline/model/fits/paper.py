"""The paper's fit: Levenberg-Marquardt on ln discharge at the interval midpoints.

Zone A (alpha, beta) from the drawn markers with z0 <= z_l, then zone B (alpha1, beta1, f)
from those above with zone A held fixed (Zhang, Tao & Zhu, §4). Undrawn markers are left
out and a step's interval is replaced by its midpoint: the biases the ``censored`` fit
removes. Parameters are fitted as logs (so they stay positive); standard errors come
from the Jacobian, s**2 (J'J)^-1, zone B's conditional on zone A.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import least_squares

from pipeline.model.fits.observations import MarkerObservations
from pipeline.model.fits.result import FLOW_PARAMETERS, FitResult, correlation_r, failed, log_scale_intervals
from pipeline.model.fits.status import optimiser_stop, run_checks, status_of
from pipeline.model.theory import TwoZoneParams, log_discharge
from pipeline.model.theory.sensitivity import log_discharge_gradient

_BIG = 1e6  # residual given to a point whose model value overflowed


def _model(log_theta, which, fixed, x, z, z_l, dip):
    # LM may try a step to a huge ln parameter: its exp overflows to inf, and the residual
    # and Jacobian of such a point are replaced (``_lm``); no warning should escape
    with np.errstate(all="ignore"):
        theta = np.exp(log_theta)
        if not np.all(np.isfinite(theta) & (theta > 0)):  # not a model: residuals _BIG, no slope
            return np.full(x.size, np.nan), np.zeros((x.size, len(which)))
        values = dict(fixed)
        values.update(zip(which, theta))
        p = TwoZoneParams(*(values[k] for k in FLOW_PARAMETERS), z_l=z_l, dip_deg=dip)
        mu, grad = log_discharge_gradient(x, z, p)
        cols = [FLOW_PARAMETERS.index(k) for k in which]
        return mu, grad[:, cols] * theta


def _start(which, fixed, x, z, y, z_l, dip, grids):
    """Best point of a coarse log grid: LM converges from there."""
    best, best_sse = None, np.inf
    for point in np.array(np.meshgrid(*grids, indexing="ij")).reshape(len(grids), -1).T:
        values = {**fixed, **dict(zip(which, point))}
        p = TwoZoneParams(*(values[k] for k in FLOW_PARAMETERS), z_l=z_l, dip_deg=dip)
        with np.errstate(all="ignore"):
            sse = np.sum((y - log_discharge(x, z, p)) ** 2)  # no gradient needed here
        if np.isfinite(sse) and sse < best_sse:
            best, best_sse = point, sse
    return np.log(best if best is not None else np.array([g[len(g) // 2] for g in grids]))


def _lm(which, fixed, x, z, y, z_l, dip, start):
    def residuals(t):
        mu, _ = _model(t, which, fixed, x, z, z_l, dip)
        return np.nan_to_num(y - mu, nan=_BIG, posinf=_BIG, neginf=-_BIG)

    def jacobian(t):
        _, g = _model(t, which, fixed, x, z, z_l, dip)
        return np.nan_to_num(-g, nan=0.0, posinf=0.0, neginf=0.0)

    sol = least_squares(residuals, start, jac=jacobian, method="lm", x_scale="jac")
    sse = float(np.sum(sol.fun**2))
    dof = max(1, y.size - len(which))
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * sse / dof
    except np.linalg.LinAlgError:
        cov = np.full((len(which), len(which)), np.nan)
    return sol, sse, cov


A_GRID = (np.array([0.3, 0.6, 1.0, 1.5, 2.2]), np.geomspace(0.02, 50.0, 9))
B_GRID = (np.array([0.2, 0.6, 1.2]), np.geomspace(0.05, 20.0, 5), np.geomspace(0.7, 7.0, 4))


def fit_paper(obs: MarkerObservations, z_l: float, *, z_l_source: str = "given") -> FitResult:
    """Fit both zones the paper's way; a failure is returned, not raised."""
    t0 = time.perf_counter()
    counts = dict(n_tests=obs.n_tests, n_markers=obs.x.size, n_drawn=int(obs.drawn.sum()))
    dip = obs.dip_deg
    y_all = obs.ln_midpoint()
    in_a = obs.drawn & (obs.z <= z_l)
    in_b = obs.drawn & (obs.z > z_l)
    if in_a.sum() < 3 or in_b.sum() < 4:
        res = failed("paper", f"too few drawn markers: {in_a.sum()} in zone A (need 3), "
                     f"{in_b.sum()} in zone B (need 4)", obs.unit, dip, **counts)
        res.z_l, res.z_l_source = z_l, z_l_source
        return res
    xa, za, ya = obs.x[in_a], obs.z[in_a], y_all[in_a]
    xb, zb, yb = obs.x[in_b], obs.z[in_b], y_all[in_b]
    placeholder = dict(alpha1=1.0, beta1=1.0, f=1.0)
    wa = ("alpha", "beta")
    start_a = _start(wa, placeholder, xa, za, ya, z_l, dip, A_GRID)
    sol_a, sse_a, cov_a = _lm(wa, placeholder, xa, za, ya, z_l, dip, start_a)
    zone_a = dict(zip(wa, np.exp(sol_a.x)))
    wb = ("alpha1", "beta1", "f")
    start_b = _start(wb, zone_a, xb, zb, yb, z_l, dip, B_GRID)
    sol_b, sse_b, cov_b = _lm(wb, zone_a, xb, zb, yb, z_l, dip, start_b)
    cov = np.zeros((5, 5))
    cov[:2, :2], cov[2:, 2:] = cov_a, cov_b
    est, se, lo, hi = log_scale_intervals(FLOW_PARAMETERS, np.concatenate([sol_a.x, sol_b.x]), cov)
    resid = np.concatenate([sol_a.fun, sol_b.fun])
    sigma = float(np.sqrt(np.sum(resid**2) / max(1, resid.size - 5)))
    est["sigma"] = sigma
    se["sigma"] = sigma / np.sqrt(2.0 * max(1, resid.size - 5))
    lo["sigma"], hi["sigma"] = sigma - 1.96 * se["sigma"], sigma + 1.96 * se["sigma"]
    converged = sol_a.success and sol_b.success and all(np.isfinite(list(est.values())))
    messages = [f"zone {z}: {optimiser_stop(s.message, False)}" for z, s in (("A", sol_a), ("B", sol_b))
                if not s.success] or ["an estimate is not finite"]
    if not converged:  # a failed fit carries no estimates (stored as NULL)
        res = failed("paper", "did not converge: " + "; ".join(messages), obs.unit, dip, **counts)
        res.z_l, res.z_l_source = z_l, z_l_source
        res.objective, res.seconds = sse_a + sse_b, time.perf_counter() - t0
        return res
    # the checks every fit passes, on -ln L of the normal model the least squares assume:
    # gradient J'r / s**2 and information J'J / s**2 (zone B's conditional on zone A)
    s2 = sigma * sigma
    grad = np.concatenate([sol_a.jac.T @ sol_a.fun, sol_b.jac.T @ sol_b.fun]) / s2
    info = np.zeros((5, 5))
    info[:2, :2], info[2:, 2:] = sol_a.jac.T @ sol_a.jac / s2, sol_b.jac.T @ sol_b.jac / s2
    start = dict(zip(FLOW_PARAMETERS, np.exp(np.concatenate([start_a, start_b]))))
    checks = run_checks(grad=grad, hess=info, estimate=est, start=start)
    if "converged" in checks:  # as every method: a fit that did not converge carries no estimates
        res = failed("paper", f"did not converge: {checks['converged']}", obs.unit, dip, **counts)
        res.z_l, res.z_l_source = z_l, z_l_source
        res.objective, res.seconds = sse_a + sse_b, time.perf_counter() - t0
        return res
    status, message = status_of(checks)
    return FitResult(
        "paper", status, message, obs.unit, dip, z_l=z_l, z_l_source=z_l_source,
        estimate=est, se=se, ci_low=lo, ci_high=hi,
        r_a=correlation_r(ya, ya - sol_a.fun), r_b=correlation_r(yb, yb - sol_b.fun),
        objective=sse_a + sse_b, n_evaluations=int(sol_a.nfev + sol_b.nfev),
        seconds=time.perf_counter() - t0, **counts, checks_failed=tuple(checks),
    )
