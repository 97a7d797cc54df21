"""Which flow law do a scheme's markers support? Every law fitted with one likelihood, compared.

Each law of ``pipeline.model.laws`` is fitted to the pooled markers by maximum likelihood with
the default fit's likelihood: censored normal (``stats.censored``: a drawn marker's ln
discharge lies in its step's interval, an undrawn marker's beyond all that was drawn),
with the misread-step and lost-marker terms of ``stats.contaminated`` when the default fit is
the robust one. So the log-likelihoods are comparable; ``two_zone`` is the default fit
itself (``fits.fit_scheme``), not a second implementation. The laws are ranked by BIC
(k ln n - 2 ln L), with AIC (2k - 2 ln L), Akaike weights and, for the nested pairs
kinematic in one_zone in two_zone, a likelihood-ratio test (docs/laws.md); each fit is
judged by the same checks as every fit (``pipeline.model.fits.status``). Pure: no storage,
no I/O.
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
from pipeline.model.fits.result import CONTAMINATION, PLAUSIBLE, Z95
from pipeline.model.fits.robust import ETA_BOX, P_MAX, START_P
from pipeline.model.fits.status import add_failed_check, optimiser_stop, run_checks, status_of
from pipeline.model.identification import parameter_problem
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
    status: str  # "ok" (every check of pipeline.model.fits.status passed), "suspect" or "failed"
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
    checks_failed: tuple[str, ...] = ()  # pipeline.model.fits.status checks that failed
    z_l_source: str | None = None  # two_zone: "given" or "estimated" (then it nests one_zone)
    indistinct_from: str | None = None  # the law the data cannot tell this one from (``rank``)

    @property
    def usable(self) -> bool:
        return self.status != "failed" and math.isfinite(self.loglik)

    def theta(self, law: FlowLaw) -> np.ndarray:
        """The flow parameters as fitted, in ``law.names``' order (``law``: this fit's law)."""
        return np.array([self.estimate[n] for n in law.names], float)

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


def _not_converged(sol) -> str:
    """Why the best run is not an optimum, in the user's terms (no optimiser text)."""
    if sol is None:
        return "no start was representable"
    jac = np.asarray(sol.jac, float)
    gradient = (f" (largest gradient component {np.max(np.abs(jac)):.2g} >= {_GTOL:g})"
                if jac.size and np.all(np.isfinite(jac)) else " (gradient not finite)")
    return optimiser_stop(sol.message, False) + gradient


def uses_contamination() -> bool:
    """Whether the default fit's likelihood has the contamination terms (the robust fit)."""
    return DEFAULT_METHOD == "robust"


def fit_law(law: FlowLaw, obs: MarkerObservations, contamination: bool | None = None, *,
            start: dict | None = None, extra_starts: list[dict] | tuple = ()) -> LawFit:
    """Maximum likelihood fit of ``law``, sigma (and the contamination terms, by default
    when the default fit has them) to pooled markers; failures are returned.

    ``start``: estimates of an earlier fit ({name: value}, as ``LawFit.estimate``) to start
    from alone (the held-out folds start from the pooled fit); the law's own starts are
    tried only when that run does not converge. ``extra_starts``: tried beside the law's
    own (a nested law's optimum); the best optimum is kept."""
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
    for extra_start in extra_starts:
        if all(math.isfinite(extra_start.get(n, math.nan)) for n in (*law.names, "sigma")):
            p0 = [float(np.clip(extra_start.get(n, START_P), 1e-12, 0.999 * P_MAX)) for n in extra]
            starts.append(([extra_start[n] for n in law.names], extra_start["sigma"],
                           [math.log(p / (P_MAX - p)) for p in p0]))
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
        return LawFit(status="failed", message=f"did not converge: {_not_converged(best)}",
                      seconds=time.perf_counter() - t0, **base)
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
    margin = 0.01  # in the free coordinates, as the two-zone fit's edge
    edge = np.array([not lo + margin < v < hi - margin for v, lo, hi in zip(u, objective.lower, objective.upper)])
    edge[n_flow:] = u[n_flow:] > objective.upper[n_flow:] - margin  # a share of 0 is an estimate, not a bound
    # the checks every fit passes (pipeline.model.fits.status), the information and the
    # uncertainties conditional on the contamination terms, as the standard errors are
    free = ~edge[:n_flow]
    checks = run_checks(grad=np.asarray(best.jac, float)[:n_flow][free], hess=hess[np.ix_(free, free)],
                        estimate={k: v for k, v in estimate.items() if k not in extra},
                        start=dict(zip(names, [*law.starts()[0], START_SIGMA])))
    checks.pop("bounds", None)  # the law's own box, not the two-zone one
    checks.pop("moved", None) if carried else None  # an earlier fit's optimum carried over need not move
    if edge.any():
        checks["bounds"] = f"at a bound: {', '.join(n for n, e in zip([*names, *extra], edge) if e)}"
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):  # log-scale Wald intervals, as two_zone's
        rel = np.array([se[n] / estimate[n] for n in names])
        low = dict(zip(names, map(float, np.array([estimate[n] for n in names]) * np.exp(-Z95 * rel))))
        high = dict(zip(names, map(float, np.array([estimate[n] for n in names]) * np.exp(Z95 * rel))))
    problems = [f"{n} not identified: {why}" for n in names
                if (why := parameter_problem(n, estimate[n], se[n], low[n], high[n]))]
    if problems:
        checks["identified"] = "; ".join(problems)
    if "converged" in checks:
        return LawFit(status="failed", message=f"did not converge: {checks['converged']}",
                      seconds=time.perf_counter() - t0, **base)
    status, message = status_of(checks)
    return LawFit(status=status, message=message, loglik=-float(best.fun), estimate=estimate, se=se,
                  seconds=time.perf_counter() - t0, checks_failed=tuple(checks), **base)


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
                  loglik=-float(fit.objective) if usable else math.nan, estimate=estimate, se=se, seconds=fit.seconds,
                  checks_failed=tuple(fit.checks_failed), z_l_source=fit.z_l_source)


def nested_start(small: LawFit | None, big: str) -> dict | None:
    """The optimum of a law nested in ``big`` as a start of ``big`` (None when there is none):
    kinematic is one_zone at alpha = 1; one_zone is two_zone with zone B continuing zone A."""
    if small is None or not small.usable:
        return None
    e = small.estimate
    shares = {k: e[k] for k in CONTAMINATION if k in e}
    if (small.model, big) == ("kinematic", "one_zone"):
        return {"alpha": 1.0, "beta": e["beta"], "sigma": e["sigma"], **shares}
    if (small.model, big) == ("one_zone", "two_zone"):
        return {"alpha": e["alpha"], "beta": e["beta"], "alpha1": e["alpha"], "beta1": e["beta"], "f": 1.0,
                "sigma": e["sigma"], **shares}
    return None


NESTING_TOL = 1e-3  # [ln L]: a law this far below one nested in it has not found its own optimum


def judge_nesting(fits: dict[str, LawFit], two_zone_fit: FitResult | None) -> None:
    """A law never fits worse than a law nested in it: where it does (two_zone with z_L
    estimated below one_zone), the larger law's optimum lies in the nested limit, and its
    own parameters are not identified. Recorded on the fits in place."""
    one, two = fits.get("one_zone"), fits.get("two_zone")
    if one is None or two is None or not (one.usable and two.usable) or two.z_l_source != "estimated":
        return
    if one.loglik <= two.loglik + NESTING_TOL or two_zone_fit is None:
        return
    add_failed_check(two_zone_fit, "identified",
                     f"zone B not identified: one_zone, the two-zone law with z_L above every marker, fits better "
                     f"(ln L {one.loglik:.2f} against {two.loglik:.2f} at the best z_L below the top markers)",
                     replace=False)
    fits["two_zone"] = _from_two_zone(two_zone_fit, two.n_observations)
    fits["two_zone"].seconds = two.seconds


def _two_zone(obs: MarkerObservations, z_l: float | None, starts: list[dict]) -> tuple[LawFit, FitResult]:
    t0 = time.perf_counter()
    fit = fit_scheme(obs, DEFAULT_METHOD, z_l, starts=starts)
    lf = _from_two_zone(fit, int(obs.x.size))
    lf.seconds = time.perf_counter() - t0
    return lf, fit


# -- comparison ------------------------------------------------------------------------------


NESTING_ORDER = ("kinematic", "one_zone", "ellipse", "two_zone")  # each after the laws nested in it


def compare_laws(observations: MarkerObservations, z_l: float | None, laws=LAW_NAMES, *,
                 two_zone_fit: FitResult | None = None, prefitted: dict[str, LawFit] | None = None) -> list[LawFit]:
    """Every law in ``laws`` fitted to the scheme's pooled markers and ranked.

    ``z_l`` [U] is the two-zone fit's demarcation level (None: estimated, and counted as a
    parameter); ``two_zone_fit`` reuses a fit the analysis already made (and is judged in
    place against the law nested in it, ``judge_nesting``); ``prefitted``: laws already
    fitted ({name: LawFit}). Never raises for bad data: a law that cannot be fitted is a
    failed LawFit with its reason.
    """
    unknown = [name for name in laws if name not in LAW_NAMES]
    if unknown:
        raise ValueError(f"unknown flow law(s) {', '.join(map(repr, unknown))}; known: {', '.join(LAW_NAMES)}")
    n = int(observations.x.size)
    fits: dict[str, LawFit] = dict(prefitted or {})
    # nested laws first: a law starts from the optimum of the law nested in it too
    for name in sorted(laws, key=lambda m: NESTING_ORDER.index(m)):
        if name in fits:
            continue
        t0 = time.perf_counter()
        nested = [st for small, big in NESTED_IN.items() if big == name
                  if (st := nested_start(fits.get(small), name)) is not None]
        try:
            if name == "two_zone":
                if two_zone_fit is not None:
                    lf = _from_two_zone(two_zone_fit, n)
                else:
                    lf, two_zone_fit = _two_zone(observations, z_l, nested)
            else:
                lf = fit_law(make_law(name), observations, extra_starts=nested)
        except Exception as exc:  # a numerical failure is a result to store, not a crash
            k = len(make_law(name).parameters) + 1 + (2 if uses_contamination() else 0)
            lf = LawFit(model=name, status="failed", message=f"{type(exc).__name__}: {exc}", n_parameters=k,
                        n_observations=n, seconds=time.perf_counter() - t0)
        fits[name] = lf
    judge_nesting(fits, two_zone_fit)
    return rank([fits[name] for name in laws])


MAXIMUM_CHECKS = ("converged", "information", "moved")  # a fit failing one: its ln L may not be the maximum
DISTINCT_BIC = 6.0  # a BIC difference below this ("positive" evidence at most) does not tell two laws apart


def rank(fits: list[LawFit]) -> list[LawFit]:
    """Fill in AIC, BIC, ΔAIC, Akaike weights, the preferred law and the nested LRTs.

    The preferred law has the smallest BIC among the laws whose maximum is sound (no failed
    MAXIMUM_CHECKS; when none is, among those with estimates):
    between nested laws AIC picks the larger one whenever the likelihood ratio exceeds
    e^(extra parameters) (for one parameter 16 % of the time when the smaller is true);
    BIC's penalty grows with the markers' number and chose the generating law in every
    scheme of ``benchmarks/bench_laws.py``. When AIC prefers another law than BIC, or the
    next law's BIC is less than DISTINCT_BIC above, the data do not tell the two apart: no
    law is preferred and each names the other in ``indistinct_from``. The likelihood-ratio
    test of a nested pair is made only where the pair is nested: two_zone nests one_zone
    only with z_L estimated (z_L above every marker is one_zone).
    """
    for lf in fits:
        if lf.usable:
            lf.aic = 2 * lf.n_parameters - 2 * lf.loglik
            lf.bic = lf.n_parameters * math.log(max(lf.n_observations, 1)) - 2 * lf.loglik
        else:
            lf.aic = lf.bic = math.nan
        lf.preferred, lf.akaike_weight, lf.delta_aic, lf.indistinct_from = False, 0.0, math.nan, None
    usable = [lf for lf in fits if lf.usable]
    # a law whose maximum is in doubt cannot be preferred; one whose maximum is sound but
    # leaves a parameter undetermined can (its own status says so)
    candidates = [lf for lf in usable if not set(lf.checks_failed) & set(MAXIMUM_CHECKS)] or usable
    if candidates:
        by_bic = sorted(candidates, key=lambda lf: (lf.bic, lf.n_parameters))
        best, by_aic = by_bic[0], min(candidates, key=lambda lf: (lf.aic, lf.n_parameters))
        rival = by_aic if by_aic is not best else (
            by_bic[1] if len(by_bic) > 1 and by_bic[1].bic - best.bic < DISTINCT_BIC else None)
        if rival is None:
            best.preferred = True
        else:
            best.indistinct_from, rival.indistinct_from = rival.model, best.model
        least_aic = min(lf.aic for lf in usable)
        rel = np.array([lf.aic - least_aic for lf in usable])
        w = np.exp(-0.5 * rel)
        for lf, d, wi in zip(usable, rel, w / w.sum()):
            lf.delta_aic, lf.akaike_weight = float(d), float(wi)
    by_name = {lf.model: lf for lf in fits}
    for small, big in NESTED_IN.items():
        s, b = by_name.get(small), by_name.get(big)
        if s is None or b is None or (big == "two_zone" and b.z_l_source != "estimated"):
            continue
        s.lrt_against = big
        s.lrt_df = b.n_parameters - s.n_parameters
        if s.usable and b.usable and s.lrt_df > 0:
            # the larger law's optimiser may stop a little below the nested optimum: statistic >= 0
            s.lrt_statistic = max(0.0, 2.0 * (b.loglik - s.loglik))
            s.lrt_p_value = float(chi2.sf(s.lrt_statistic, s.lrt_df))
    return fits


def chosen(fits: list[LawFit]) -> list[LawFit]:
    """The laws the data support: the preferred one, or both of a pair not told apart."""
    preferred = [lf for lf in fits if lf.preferred]
    return preferred or [lf for lf in fits if lf.indistinct_from is not None]


def preference_sentence(fits: list[LawFit]) -> str:
    """One sentence: which law the data prefer and by how much, or which two they cannot tell apart."""
    best = next((lf for lf in fits if lf.preferred), None)
    pair = [lf for lf in fits if lf.indistinct_from is not None]
    if best is None and len(pair) == 2:
        a, b = sorted(pair, key=lambda lf: lf.bic)
        by_aic = min(pair, key=lambda lf: lf.aic)
        why = (f"BIC prefers {a.model} by {b.bic - a.bic:.1f}, AIC prefers {by_aic.model} by "
               f"{abs(a.aic - b.aic):.1f}" if by_aic is not a else
               f"BIC prefers {a.model} by only {b.bic - a.bic:.1f} (ΔAIC {b.aic - a.aic:+.1f})")
        return f"{a.model} and {b.model} not distinguishable: {why}"
    if best is None:
        reasons = "; ".join(f"{lf.model}: {lf.message}" for lf in fits)
        return f"no law could be fitted ({reasons})"
    others = sorted((lf for lf in fits if lf.usable and lf is not best), key=lambda lf: lf.bic)
    if not others:
        return f"{best.model} preferred: the only law that could be fitted"
    runner = others[0]
    return (f"{best.model} preferred: BIC {runner.bic - best.bic:.1f} lower than {runner.model}'s "
            f"(ΔAIC {runner.aic - best.aic:+.1f}, Akaike weight {best.akaike_weight:.3f})")
