"""The ``robust`` fit: censored maximum likelihood with misread-step and lost-marker terms.

The likelihood is ``stats.contaminated``: with probability p_m a drawn marker's recorded step
is unrelated to its discharge, with probability p_l a drawn marker is recorded undrawn.
theta = (alpha, beta, alpha1, beta1, f) and sigma are fitted as logs, p_m and p_l as
p = P_MAX expit(eta) (so 0 < p < 0.5: a record that is mostly wrong is not a record),
with BFGS preconditioned by the observed information at the start. Uncertainties come
from the observed information in (ln theta, ln sigma, p_m, p_l): there it stays positive
definite when a p is at its lower end 0, where eta's curvature vanishes. A p that sits on
its constraint p >= 0 gets the one-sided interval [0, u], u where -ln L has risen
chi2(1, 0.95)/2 along p (by its slope and curvature there), and the other parameters'
uncertainties are conditional on it; otherwise p's intervals are Wald intervals clipped
to [0, P_MAX].

``fixed`` holds p_m and p_l fixed (the per-repetition fits use the pooled ones). A flow
parameter the gradient holds at an edge of PLAUSIBLE is pinned there and the others
refitted; the fit is then ``suspect`` (check ``bounds``).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.special import expit

from pipeline.model.fits.censored import DEFAULT_START, NAMES
from pipeline.model.fits.observations import MarkerObservations
from pipeline.model.fits.optimise import preconditioned_bfgs
from pipeline.model.fits.result import (
    CONTAMINATION,
    HALF_CHI2_95,
    PLAUSIBLE,
    Z95,
    FitResult,
    SuspectMarker,
    failed,
    log_scale_intervals,
    too_few_markers,
    zone_correlations,
)
from pipeline.model.fits.status import pinned, run_checks, status_of
from pipeline.model.stats.contaminated import contaminated_loglik, expected_step_interval, marker_posteriors
from pipeline.model.theory import TwoZoneParams, log_discharge
from pipeline.model.theory.sensitivity import log_discharge_gradient

METHOD = "robust"
P_MAX = 0.5
ETA_BOX = (-30.0, 8.0)  # eta beyond: p below 1e-13 or above 0.49983
_LOWER = np.concatenate([np.log([PLAUSIBLE[k][0] for k in NAMES]), [ETA_BOX[0]] * 2])
_UPPER = np.concatenate([np.log([PLAUSIBLE[k][1] for k in NAMES]), [ETA_BOX[1]] * 2])
START_P = 0.01
CONTAMINATION_START_MAX = 0.2  # a start's p above this is taken down to it
SUSPECT_PROBABILITY = 0.5  # a marker's posterior at or above this is reported
ACTIVE_P = 1e-6  # a p below this with a gradient pushing it down sits on its constraint p >= 0


def _p(eta):
    return P_MAX * expit(eta)


def _eta(p):
    q = np.clip(np.asarray(p, float) / P_MAX, 1e-13, 1 - 1e-13)
    return np.log(q / (1 - q))


class _Model:
    """-ln L of one scheme's markers at a given z_L, in the optimiser's and the natural coordinates."""

    def __init__(self, obs: MarkerObservations, z_l: float):
        self.obs, self.z_l = obs, z_l
        self.ln_total, self.n_steps = obs.ln_total(), obs.n_steps()

    def natural(self, v):
        """-ln L and gradient in (ln theta, ln sigma, p_m, p_l); (inf, NaN) where not representable."""
        theta = np.exp(v[:6])
        p = TwoZoneParams(*theta[:5], z_l=self.z_l, dip_deg=self.obs.dip_deg)
        with np.errstate(all="ignore"):
            mu, g = log_discharge_gradient(self.obs.x, self.obs.z, p)
            ll, d_mu, d_ls, d_pm, d_pl = contaminated_loglik(mu, theta[5], self.obs.ln_lo, self.obs.ln_hi,
                                                             self.ln_total, self.n_steps, v[6], v[7])
        used = d_mu != 0.0  # far-off markers: certain, and their gradient may have overflowed
        grad = np.empty(8)
        grad[:5] = (d_mu[used] @ g[used]) * theta[:5]
        grad[5:] = d_ls, d_pm, d_pl
        if not (np.isfinite(ll) and np.all(np.isfinite(grad))):
            return np.inf, np.full(8, np.nan)
        return -ll, -grad

    def mu(self, v):
        theta = np.exp(v[:5])
        with np.errstate(all="ignore"):
            return log_discharge(self.obs.x, self.obs.z, TwoZoneParams(*theta, z_l=self.z_l, dip_deg=self.obs.dip_deg))


class _Frame:
    """Which optimiser coordinates (ln theta, ln sigma, eta_m, eta_l) move; the rest keep
    ``template``'s values (held contamination, or a parameter pinned at a bound)."""

    def __init__(self, template, free):
        self.template, self.free = np.asarray(template, float), np.asarray(free, bool)

    def full(self, u):
        out = self.template.copy()
        out[self.free] = u
        return out


def _objective(u, model: _Model, frame: _Frame):
    """-ln L and gradient in the optimiser's free coordinates."""
    full = frame.full(u)
    if not np.all((full > _LOWER) & (full < _UPPER)):
        return 1e300, np.zeros(u.size)  # outside the box: a wall the line search backs off
    v = np.concatenate([full[:6], _p(full[6:])])
    f, g = model.natural(v)
    if not np.isfinite(f):
        return 1e300, np.zeros(u.size)
    g = g.copy()
    g[6:] *= v[6:] * (1.0 - v[6:] / P_MAX)  # dp/d eta
    return f, g[frame.free]


def _minimise(frame: _Frame, model: _Model):
    """BFGS with restarts; a flow parameter the gradient holds at a bound is then pinned
    there and the rest refitted (BFGS stalls against the wall). Returns (full u, n_eval)."""
    u0, n_eval = frame.template[frame.free], 0
    for attempt in range(2):
        for _ in range(4 if attempt == 0 else 2):  # a restart re-measures the curvature
            sol = preconditioned_bfgs(_objective, u0, _hessian_u(u0, model, frame), args=(model, frame))
            n_eval += int(sol.nfev)
            u0 = sol.x
            if sol.success:
                return frame.full(sol.x), n_eval
        full = frame.full(sol.x)
        everything = _Frame(full, frame.free | (np.arange(8) < 6))
        grad = np.zeros(8)
        grad[everything.free] = _objective(full[everything.free], model, everything)[1]
        walls = pinned(full[:6], grad[:6], _LOWER[:6], _UPPER[:6]) & frame.free[:6]
        if attempt or not walls.any():
            return full, n_eval
        frame = _Frame(full, frame.free & ~np.concatenate([walls, [False, False]]))
        u0 = frame.template[frame.free]


def _hessian_natural(v, model: _Model, h=1e-5):
    """Observed information in natural coordinates, by differences of the analytic gradient."""
    n = v.size
    hess = np.empty((n, n))
    for j in range(n):
        e = np.zeros(n)
        step = h if j < 6 else max(1e-7, 1e-3 * v[j])
        e[j] = step
        if j >= 6 and v[j] - step <= 0:  # forward difference at p's lower end
            hess[:, j] = (model.natural(v + e)[1] - model.natural(v)[1]) / step
        else:
            hess[:, j] = (model.natural(v + e)[1] - model.natural(v - e)[1]) / (2 * step)
    return 0.5 * (hess + hess.T)


def _hessian_u(u, model, frame, h=1e-5):
    """Curvature at the start, by forward differences: only a preconditioner."""
    n = u.size
    g0 = _objective(u, model, frame)[1]
    hess = np.empty((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        hess[:, j] = (_objective(u + e, model, frame)[1] - g0) / h
    return 0.5 * (hess + hess.T)


def _suspects(model: _Model, v, sigma) -> list[SuspectMarker]:
    obs = model.obs
    mu = model.mu(v)
    post_m, post_l = marker_posteriors(mu, sigma, obs.ln_lo, obs.ln_hi, model.ln_total, model.n_steps, v[6], v[7])
    out = []
    for kind, post in (("misread", post_m), ("lost", post_l)):
        for i in np.flatnonzero(post >= SUSPECT_PROBABILITY):
            t = int(obs.test_index[i])
            low, high = expected_step_interval(mu[i], sigma, obs.ln_cum[t])
            out.append(SuspectMarker(t, str(obs.marker_id[i]), kind, int(obs.step[i]), int(low), int(high),
                                     float(post[i])))
    return out


def fit_robust(obs: MarkerObservations, z_l: float, *, start: dict | None = None, fixed=None,
               z_l_source: str = "given") -> FitResult:
    """Fit both zones, sigma, p_m and p_l (or with ``fixed`` = (p_m, p_l)); failures are returned."""
    t0 = time.perf_counter()
    counts = dict(n_tests=obs.n_tests, n_markers=obs.x.size, n_drawn=int(obs.drawn.sum()))

    def failure(message):
        res = failed(METHOD, message, obs.unit, obs.dip_deg, **counts)
        res.z_l, res.z_l_source = z_l, z_l_source
        for d in (res.estimate, res.se, res.ci_low, res.ci_high):
            d.update(dict.fromkeys(CONTAMINATION, np.nan))
        return res

    problem = too_few_markers(obs, z_l)
    if problem:
        return failure(problem)
    values = {**DEFAULT_START, **{k: v for k, v in (start or {}).items()
                                  if k in DEFAULT_START and np.isfinite(v) and v > 0}}
    u0 = np.log([values[k] for k in NAMES])
    if fixed is None:
        p0 = [(start or {}).get(k, START_P) for k in CONTAMINATION]
        p0 = [p if np.isfinite(p) else START_P for p in p0]
        eta0 = _eta(np.clip(p0, START_P / 10, CONTAMINATION_START_MAX))
    else:
        eta0 = _eta(fixed)
    u0 = np.clip(np.concatenate([u0, eta0]), _LOWER + 1e-3, _UPPER - 1e-3)
    model = _Model(obs, z_l)
    full, n_eval = _minimise(_Frame(u0, np.arange(8) < (8 if fixed is None else 6)), model)
    v = np.concatenate([full[:6], _p(full[6:]) if fixed is None else np.asarray(fixed, float)])
    f_v, g_v = model.natural(v)
    if not np.isfinite(f_v):
        return failure("did not converge: the fit left the range where the model is representable")
    free = np.arange(8) if fixed is None else np.arange(6)
    hess = _hessian_natural(v, model)[np.ix_(free, free)]
    # p at its lower end with the gradient pushing it down: the constraint p >= 0 is active
    active = [j for j in free if j >= 6 and v[j] < ACTIVE_P and g_v[j] > 0]
    inner = [i for i, j in enumerate(free) if j not in active]
    # p on its constraint: the flow parameters' uncertainty is conditional on it (the
    # likelihood's steep rise away from p = 0 pins it far tighter than its curvature says)
    cov = np.full_like(hess, np.nan)
    sub = hess[np.ix_(inner, inner)]
    try:
        if np.linalg.eigvalsh(sub).min() > 0:
            cov[np.ix_(inner, inner)] = np.linalg.inv(sub)
    except np.linalg.LinAlgError:
        pass
    est, se, lo, hi = log_scale_intervals(NAMES, v[:6], cov[:6, :6])
    for k, j in zip(CONTAMINATION, (6, 7)):
        est[k] = float(v[j])
        if j not in free:  # held fixed
            se[k], lo[k], hi[k] = 0.0, float(v[j]), float(v[j])
        elif j in active:  # one-sided: [0, where -ln L has risen HALF_CHI2_95 along p]
            i = list(free).index(j)
            g, h = float(g_v[j]), max(float(hess[i, i]), 0.0)
            up = 2 * HALF_CHI2_95 / (g + np.sqrt(g * g + 2 * h * HALF_CHI2_95))
            se[k], lo[k], hi[k] = up / Z95, 0.0, float(min(P_MAX, v[j] + up))
        else:
            s = float(np.sqrt(cov[j, j])) if cov[j, j] > 0 else np.nan
            se[k], lo[k], hi[k] = s, max(0.0, v[j] - Z95 * s), min(P_MAX, v[j] + Z95 * s)
    walls = pinned(v[:6], g_v[:6], _LOWER[:6], _UPPER[:6])
    inner = [i for i in inner if not (free[i] < 6 and walls[free[i]])]
    checks = run_checks(grad=g_v[free][inner], hess=hess[np.ix_(inner, inner)], estimate=est, start=DEFAULT_START)
    if "converged" in checks:  # a failed fit carries no estimates (stored as NULL)
        res = failure(f"did not converge: {checks['converged']}")
        res.objective, res.n_evaluations, res.seconds = float(f_v), n_eval, time.perf_counter() - t0
        return res
    status, message = status_of(checks)
    r_a, r_b = zone_correlations(obs, est, z_l)
    return FitResult(
        METHOD, status, message, obs.unit, obs.dip_deg,
        z_l=z_l, z_l_source=z_l_source, estimate=est, se=se, ci_low=lo, ci_high=hi,
        r_a=r_a, r_b=r_b,
        objective=float(f_v), n_evaluations=n_eval, seconds=time.perf_counter() - t0, **counts,
        checks_failed=tuple(checks), suspects=_suspects(model, v, est["sigma"]) if fixed is None else [],
    )


def flow_log_covariance(obs: MarkerObservations, z_l: float, estimates: dict) -> np.ndarray | None:
    """Inverse observed information on ln(alpha, beta, alpha1, beta1, f) at ``estimates`` (the
    flow parameters, sigma, p_misread and p_lost), as ``fit_robust`` forms it: a contamination
    probability on its lower end 0 held, the rest conditional on it. None when it is not
    finite or not positive definite."""
    model = _Model(obs, z_l)
    flow = ("alpha", "beta", "alpha1", "beta1", "f", "sigma")
    v = np.concatenate([np.log([estimates[k] for k in flow]), [estimates["p_misread"], estimates["p_lost"]]])
    gradient = model.natural(v)[1]
    if not np.isfinite(gradient).all():
        return None
    hess = _hessian_natural(v, model)
    inner = [j for j in range(8) if not (j >= 6 and v[j] < ACTIVE_P and gradient[j] > 0)]
    sub = hess[np.ix_(inner, inner)]
    try:
        if not np.isfinite(sub).all() or np.linalg.eigvalsh(sub).min() <= 0:
            return None
        return np.linalg.inv(sub)[:5, :5]
    except np.linalg.LinAlgError:
        return None
