"""Which flow law do a scheme's markers support? Every law fitted with one likelihood, compared.

Each law of ``pipeline.model.laws`` is fitted to the pooled markers by maximum likelihood with
the default fit's likelihood: censored normal (``stats.censored``: a drawn marker's ln
discharge lies in its step's interval, an undrawn marker's beyond all that was drawn),
with the misread-step and lost-marker terms of ``stats.contaminated`` when the default fit is
the robust one. So the log-likelihoods are comparable; ``two_zone`` is the default fit
itself (``fits.fit_scheme``), not a second implementation. The laws are ranked by AIC
(2k - 2 ln L), with BIC (k ln n - 2 ln L), Akaike weights and, for the nested pairs
kinematic in one_zone in two_zone, a likelihood-ratio test (docs/laws.md). Pure: no
storage, no I/O.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.special import expit
from scipy.stats import chi2

from pipeline.model.fits import DEFAULT_METHOD, FLOW_PARAMETERS, FitResult, MarkerObservations, fit_scheme
from pipeline.model.fits.censored import DEFAULT_START
from pipeline.model.fits.demarcation import LIKELIHOOD_METHODS
from pipeline.model.fits.optimise import central_hessian, preconditioned_bfgs
from pipeline.model.fits.result import CONTAMINATION, PLAUSIBLE
from pipeline.model.fits.robust import ETA_BOX, P_MAX, START_P
from pipeline.model.laws import LAW_NAMES, NESTED_IN, FlowLaw, make_law
from pipeline.model.stats.censored import censored_normal_loglik
from pipeline.model.stats.contaminated import contaminated_loglik

SIGMA_BOX = PLAUSIBLE["sigma"]  # the scatter's plausible range, as the two-zone fit's
START_SIGMA = DEFAULT_START["sigma"]  # as the two-zone fit's default start
_GTOL = 1e-3  # |gradient| of -ln L below this at a stop that BFGS calls a precision loss: converged


@dataclass
class LawFit:
    """One law fitted to one scheme; a failed fit carries NaN numbers and its reason."""

    model: str
    status: str  # "ok", "boundary" (an estimate at the edge of its plausible range) or "failed"
    message: str
    n_parameters: int = 0  # flow parameters + sigma (+ z_L when estimated, + contamination terms)
    n_observations: int = 0
    loglik: float = math.nan
    aic: float = math.nan
    bic: float = math.nan
    delta_aic: float = math.nan
    akaike_weight: float = 0.0
    preferred: bool = False
    lrt_against: str | None = None
    lrt_statistic: float = math.nan
    lrt_df: int = 0
    lrt_p_value: float = math.nan
    estimate: dict = field(default_factory=dict)
    se: dict = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def usable(self) -> bool:
        return self.status != "failed" and math.isfinite(self.loglik)

    def parameters(self) -> dict:
        """{name: {"estimate": value, "se": value}} (NaN for unknown), for storage as JSON."""
        return {k: {"estimate": _num(v), "se": _num(self.se.get(k, math.nan))} for k, v in self.estimate.items()}


def _num(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


# -- fitting one law other than two_zone ---------------------------------------------------


class _Objective:
    """-ln L and its gradient in the free coordinates (law's u, ln sigma[, eta_m, eta_l]).

    With ``contamination`` the likelihood is the robust fit's (``stats.contaminated``): p_m and
    p_l are fitted as P_MAX expit(eta), as there.
    """

    def __init__(self, law: FlowLaw, obs: MarkerObservations, contamination: bool = False):
        self.law, self.obs, self.contamination = law, obs, contamination
        lo, hi = law.free_box()
        self.lower = np.append(lo, math.log(SIGMA_BOX[0]))
        self.upper = np.append(hi, math.log(SIGMA_BOX[1]))
        if contamination:
            self.loglik = contaminated_loglik
            self.ln_total, self.n_steps = obs.ln_total(), obs.n_steps()
            self.lower = np.append(self.lower, [ETA_BOX[0]] * 2)
            self.upper = np.append(self.upper, [ETA_BOX[1]] * 2)
        self.k = len(law.parameters)

    def contamination_of(self, u) -> np.ndarray:
        return P_MAX * expit(np.asarray(u[self.k + 1:], float))

    def __call__(self, u):
        k = self.k
        if not np.all((u > self.lower) & (u < self.upper)):
            return 1e300, np.zeros(u.size)  # outside the plausible box: a wall the line search backs off
        theta = self.law.from_free(u[:k])
        sigma = math.exp(u[k])
        obs = self.obs
        with np.errstate(all="ignore"):
            mu, g = self.law.log_discharge_gradient(obs.x, obs.z, theta)
            if self.contamination:
                p = self.contamination_of(u)
                ll, d_mu, d_ls, d_pm, d_pl = self.loglik(mu, sigma, obs.ln_lo, obs.ln_hi, self.ln_total,
                                                         self.n_steps, p[0], p[1])
                d_eta = np.array([d_pm, d_pl]) * p * (1.0 - p / P_MAX)
            else:
                ll, d_mu, d_ls = censored_normal_loglik(mu, sigma, obs.ln_lo, obs.ln_hi)
                d_eta = np.zeros(0)
            used = d_mu != 0.0  # far-off markers: certain, and their gradient may have overflowed
            grad = np.concatenate([(d_mu[used] @ g[used]) * self.law.dtheta_du(theta), [d_ls], d_eta])
        if not (np.isfinite(ll) and np.all(np.isfinite(grad))):
            return 1e300, np.zeros(u.size)
        return -ll, -grad

    def hessian(self, u, h=1e-5):
        return central_hessian(lambda x: self(x)[1], u, h)


def _minimise(objective: _Objective, u0):
    return preconditioned_bfgs(objective, u0, objective.hessian(u0), maxiter=400)


def _converged(sol) -> bool:
    return bool(sol.success) or bool(np.all(np.isfinite(sol.jac)) and np.max(np.abs(sol.jac)) < _GTOL)


def uses_contamination() -> bool:
    """Whether the default fit's likelihood has the contamination terms (the robust fit)."""
    return DEFAULT_METHOD == "robust"


def fit_law(law: FlowLaw, obs: MarkerObservations, contamination: bool | None = None, *,
            start: dict | None = None) -> LawFit:
    """Maximum likelihood fit of ``law``, sigma (and the contamination terms, by default
    when the default fit has them) to pooled markers; failures are returned.

    ``start``: estimates of an earlier fit ({name: value}, as ``LawFit.estimate``) to start
    from alone (the held-out folds start from the pooled fit); the law's own starts are
    tried only when that run does not converge."""
    t0 = time.perf_counter()
    contamination = uses_contamination() if contamination is None else contamination
    extra = CONTAMINATION if contamination else ()
    k = len(law.parameters) + 1 + len(extra)
    base = dict(model=law.name, n_parameters=k, n_observations=int(obs.x.size))
    if int(obs.drawn.sum()) < k + 2:
        return LawFit(status="failed", message=f"too few drawn markers: {int(obs.drawn.sum())} (need {k + 2})",
                      **base)
    objective = _Objective(law, obs, contamination)
    best = None
    eta0 = [math.log(START_P / (P_MAX - START_P))] * len(extra)
    starts = [(theta0, START_SIGMA, eta0) for theta0 in law.starts()]
    carried = bool(start) and all(math.isfinite(start.get(n, math.nan)) for n in (*law.names, "sigma"))
    if carried:
        p0 = [float(np.clip(np.nan_to_num(start.get(n, START_P), nan=START_P), 1e-12, 0.999 * P_MAX)) for n in extra]
        starts.insert(0, ([start[n] for n in law.names], start["sigma"],
                          [math.log(p / (P_MAX - p)) for p in p0]))
    for n_run, (theta0, sigma0, eta) in enumerate(starts):
        u0 = np.clip(np.concatenate([law.to_free(theta0), [math.log(sigma0)], eta]),
                     objective.lower + 1e-3, objective.upper - 1e-3)
        sol = _minimise(objective, u0)
        if not _converged(sol):  # a restart re-measures the curvature where the last run stopped
            sol = _minimise(objective, sol.x)
        if sol.fun < 1e299 and (best is None or sol.fun < best.fun):
            best = sol
        if carried and n_run == 0 and _converged(sol):  # the earlier fit's optimum carried over
            break
    if best is None or not _converged(best):
        message = "did not converge" + (f": {best.message}" if best is not None else ": no start was representable")
        return LawFit(status="failed", message=message, seconds=time.perf_counter() - t0, **base)
    u = best.x
    n_flow = len(law.parameters) + 1
    names = (*law.names, "sigma")
    values = np.append(law.from_free(u[:len(law.parameters)]), math.exp(u[len(law.parameters)]))
    # uncertainties of the flow parameters and sigma, conditional on the contamination terms
    # (a p at its lower end 0 has no curvature in eta)
    hess = objective.hessian(u)[:n_flow, :n_flow]
    try:
        cov = np.linalg.inv(hess) if np.linalg.eigvalsh(hess).min() > 0 else np.full_like(hess, np.nan)
    except np.linalg.LinAlgError:
        cov = np.full_like(hess, np.nan)
    se_u = np.sqrt(np.where(np.diag(cov) > 0, np.diag(cov), np.nan))
    jac = np.append(law.dtheta_du(values[:-1]), values[-1])  # d theta / d u, delta method
    estimate = dict(zip(names, map(float, values)))
    se = dict(zip(names, map(float, np.abs(jac) * se_u)))
    for name, p in zip(extra, objective.contamination_of(u)):
        estimate[name], se[name] = float(p), math.nan
    messages = [str(best.message)]
    margin = 0.01  # in the free coordinates, as the two-zone fit's edge
    at_edge = [n for n, v, lo, hi in zip(names, u, objective.lower, objective.upper)
               if not lo + margin < v < hi - margin]
    if at_edge:
        messages.append(f"at the edge of the plausible range: {', '.join(at_edge)}")
    if not np.all(np.isfinite(se_u)):
        messages.append("observed information not positive definite: no standard errors")
    return LawFit(status="boundary" if at_edge else "ok", message="; ".join(messages), loglik=-float(best.fun),
                  estimate=estimate, se=se, seconds=time.perf_counter() - t0, **base)


def _from_two_zone(fit: FitResult, n_observations: int) -> LawFit:
    """The default two-zone fit as a LawFit (its objective is -ln L of the same likelihood)."""
    flow = list(FLOW_PARAMETERS)
    extra = [k for k in CONTAMINATION if k in fit.estimate]  # contamination terms
    k = len(flow) + 1 + len(extra) + (1 if fit.z_l_source == "estimated" else 0)
    names = [*flow, "sigma", *extra] + (["z_l"] if fit.z_l_source == "estimated" else [])
    estimate = {n: float(fit.estimate.get(n, math.nan)) for n in names if n != "z_l"}
    se = {n: float(fit.se.get(n, math.nan)) for n in estimate}
    estimate["z_l"], se["z_l"] = float(fit.z_l), math.nan
    usable = fit.usable and fit.method in LIKELIHOOD_METHODS and math.isfinite(fit.objective)
    status = fit.status if usable else "failed"
    message = fit.message if fit.method in LIKELIHOOD_METHODS else f"the {fit.method} fit has no likelihood"
    return LawFit(model="two_zone", status=status, message=message, n_parameters=k, n_observations=n_observations,
                  loglik=-float(fit.objective) if usable else math.nan, estimate=estimate, se=se, seconds=fit.seconds)


def _two_zone(obs: MarkerObservations, z_l: float | None) -> LawFit:
    t0 = time.perf_counter()
    lf = _from_two_zone(fit_scheme(obs, DEFAULT_METHOD, z_l), int(obs.x.size))
    lf.seconds = time.perf_counter() - t0
    return lf


# -- comparison ------------------------------------------------------------------------------


def compare_laws(observations: MarkerObservations, z_l: float | None, laws=LAW_NAMES, *,
                 two_zone_fit: FitResult | None = None) -> list[LawFit]:
    """Every law in ``laws`` fitted to the scheme's pooled markers and ranked.

    ``z_l`` [U] is the two-zone fit's demarcation level (None: estimated, and counted as a
    parameter); ``two_zone_fit`` reuses a fit the analysis already made. Never raises for
    bad data: a law that cannot be fitted is a failed LawFit with its reason.
    """
    unknown = [name for name in laws if name not in LAW_NAMES]
    if unknown:
        raise ValueError(f"unknown flow law(s) {', '.join(map(repr, unknown))}; known: {', '.join(LAW_NAMES)}")
    n = int(observations.x.size)
    fits = []
    for name in laws:
        t0 = time.perf_counter()
        try:
            if name == "two_zone":
                lf = _from_two_zone(two_zone_fit, n) if two_zone_fit is not None else _two_zone(observations, z_l)
            else:
                lf = fit_law(make_law(name), observations)
        except Exception as exc:  # a numerical failure is a result to store, not a crash
            k = len(make_law(name).parameters) + 1 + (2 if uses_contamination() else 0)
            lf = LawFit(model=name, status="failed", message=f"{type(exc).__name__}: {exc}", n_parameters=k,
                        n_observations=n, seconds=time.perf_counter() - t0)
        fits.append(lf)
    return rank(fits)


def rank(fits: list[LawFit]) -> list[LawFit]:
    """Fill in AIC, BIC, ΔAIC, Akaike weights, the preferred law and the nested LRTs.

    The preferred law has the smallest BIC: between nested laws AIC picks the larger one
    whenever the likelihood ratio exceeds e^(extra parameters) (for one parameter 16 % of
    the time when the smaller is true); BIC's penalty grows with the markers' number and
    chose the generating law in every scheme of ``benchmarks/bench_laws.py``.
    """
    for lf in fits:
        if lf.usable:
            lf.aic = 2 * lf.n_parameters - 2 * lf.loglik
            lf.bic = lf.n_parameters * math.log(max(lf.n_observations, 1)) - 2 * lf.loglik
        else:
            lf.aic = lf.bic = math.nan
        lf.preferred, lf.akaike_weight, lf.delta_aic = False, 0.0, math.nan
    usable = [lf for lf in fits if lf.usable]
    if usable:
        best = min(usable, key=lambda lf: (lf.bic, lf.n_parameters))
        best.preferred = True
        least_aic = min(lf.aic for lf in usable)
        rel = np.array([lf.aic - least_aic for lf in usable])
        w = np.exp(-0.5 * rel)
        for lf, d, wi in zip(usable, rel, w / w.sum()):
            lf.delta_aic, lf.akaike_weight = float(d), float(wi)
    by_name = {lf.model: lf for lf in fits}
    for small, big in NESTED_IN.items():
        s, b = by_name.get(small), by_name.get(big)
        if s is None or b is None:
            continue
        s.lrt_against = big
        s.lrt_df = b.n_parameters - s.n_parameters
        if s.usable and b.usable and s.lrt_df > 0:
            # the larger law's optimiser may stop a little below the nested optimum: statistic >= 0
            s.lrt_statistic = max(0.0, 2.0 * (b.loglik - s.loglik))
            s.lrt_p_value = float(chi2.sf(s.lrt_statistic, s.lrt_df))
    return fits


def preference_sentence(fits: list[LawFit]) -> str:
    """One sentence: which law the data prefer and by how much."""
    best = next((lf for lf in fits if lf.preferred), None)
    if best is None:
        reasons = "; ".join(f"{lf.model}: {lf.message}" for lf in fits)
        return f"no law could be fitted ({reasons})"
    others = sorted((lf for lf in fits if lf.usable and lf is not best), key=lambda lf: lf.bic)
    if not others:
        return f"{best.model} preferred: the only law that could be fitted"
    runner = others[0]
    return (f"{best.model} preferred: BIC {runner.bic - best.bic:.1f} lower than {runner.model}'s "
            f"(ΔAIC {runner.aic - best.aic:+.1f}, Akaike weight {best.akaike_weight:.3f})")
