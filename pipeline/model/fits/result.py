"""The outcome of one fit: estimates with uncertainties, or a failure with its reason.

A failed fit is a result, not an exception: it carries ``status = "failed"`` and a message,
and NaN estimates (stored as NULL). A fit that ended but fails one of the checks of
``fits.status`` is ``suspect``, with the failed checks named in ``checks_failed``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pipeline.model.theory import TwoZoneParams, log_discharge

FLOW_PARAMETERS = ("alpha", "beta", "alpha1", "beta1", "f")
# Estimates outside this box are not physical draw (or are unidentified); a fit that ends
# there is reported as "suspect" (check "bounds"): usable, but its uncertainties are not.
PLAUSIBLE = dict(alpha=(1e-3, 20.0), beta=(1e-6, 1e6), alpha1=(1e-3, 20.0), beta1=(1e-6, 1e6),
                 f=(1e-3, 1e3), sigma=(1e-3, 10.0))
STATUSES = ("ok", "suspect", "failed")
CONTAMINATION = ("p_misread", "p_lost")  # estimated by the robust fit only
Z95 = 1.959963984540054  # two-sided 95 % normal quantile
HALF_CHI2_95 = 1.920729410347062  # chi2(1).ppf(0.95) / 2: a 95 % profile interval's rise in -ln L


@dataclass
class FitResult:
    """Estimates are in the fit's length unit ``unit``; sigma is in ln(discharge)."""

    method: str
    status: str  # "ok", "suspect" (a check failed: ``checks_failed``) or "failed"
    message: str
    unit: str
    dip_deg: float
    z_l: float = math.nan
    z_l_source: str = "given"  # "given" (mean of the tests' z_demarcation) or "estimated"
    z_l_low: float = math.nan  # 95 % profile interval when estimated
    z_l_high: float = math.nan
    z_l_profile: tuple = ()  # (levels, objective) of the z_L profile when estimated
    z_l_profile_estimates: dict = field(default_factory=dict, repr=False)  # level -> its fit's estimates
    estimate: dict = field(default_factory=dict)  # FLOW_PARAMETERS, "sigma" (and CONTAMINATION)
    se: dict = field(default_factory=dict)
    ci_low: dict = field(default_factory=dict)
    ci_high: dict = field(default_factory=dict)
    r_a: float = math.nan
    r_b: float = math.nan
    n_tests: int = 0
    n_markers: int = 0
    n_drawn: int = 0
    objective: float = math.nan  # -log-likelihood (censored) or sum of squares (paper)
    n_evaluations: int = 0
    seconds: float = 0.0
    checks_failed: tuple[str, ...] = ()  # names of fits.status checks that failed
    beyond_wall_share: float = math.nan  # share of the IEZ beyond the walls (largest over the draw heights)
    suspects: list = field(default_factory=list)  # SuspectMarker, robust fits only

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def usable(self) -> bool:
        """Estimates exist (status ok or suspect)."""
        return self.status != "failed"

    def params(self) -> TwoZoneParams:
        """The fitted model (raises ValueError for a failed fit)."""
        if not self.usable:
            raise ValueError(f"{self.method} fit failed: {self.message}")
        return TwoZoneParams(*(self.estimate[k] for k in FLOW_PARAMETERS), z_l=self.z_l, dip_deg=self.dip_deg)


@dataclass(frozen=True)
class SuspectMarker:
    """A marker the robust fit believes misread or lost.

    ``expected_low``/``expected_high``: the steps bracketing the central 90 % of the
    model's predictive distribution of its discharge; 0 means beyond the last step.
    """

    test_index: int
    marker_id: str
    kind: str  # "misread" or "lost"
    recorded_step: int  # 0: recorded undrawn
    expected_low: int
    expected_high: int
    probability: float


def failed(method: str, message: str, unit: str, dip_deg: float, **counts) -> FitResult:
    nan = {k: math.nan for k in (*FLOW_PARAMETERS, "sigma")}
    return FitResult(method, "failed", message, unit, dip_deg, estimate=dict(nan), se=dict(nan),
                     ci_low=dict(nan), ci_high=dict(nan), **counts)


def outside_plausible(estimate: dict, margin: float = 0.01) -> list[str]:
    """Names of estimates within ``margin`` (in ln) of the PLAUSIBLE box's edges, or outside."""
    return [k for k, (lo, hi) in PLAUSIBLE.items() if k in estimate and np.isfinite(estimate[k])
            and not lo * np.exp(margin) < estimate[k] < hi * np.exp(-margin)]


def log_scale_intervals(names, log_values, log_cov):
    """Estimates, delta-method SEs and Wald 95 % intervals of parameters fitted as logs.

    Intervals are exp(ln value -+ 1.96 se_ln): positive and asymmetric, like the parameters.
    A covariance that is not positive definite gives NaN uncertainties.
    """
    with np.errstate(over="ignore"):  # a diverged fit's estimate is inf, not a warning
        values = np.exp(np.asarray(log_values, float))
    cov = np.asarray(log_cov, float)
    var = np.diag(cov) if cov.size else np.full(values.size, np.nan)
    se_log = np.sqrt(np.where(var > 0, var, np.nan))
    est = dict(zip(names, values))
    se = dict(zip(names, values * se_log))
    with np.errstate(over="ignore"):  # an unidentified parameter's interval is (0, inf)
        lo = dict(zip(names, values * np.exp(-Z95 * se_log)))
        hi = dict(zip(names, values * np.exp(Z95 * se_log)))
    return est, se, lo, hi


def correlation_r(observed, fitted) -> float:
    """The regression's correlation coefficient r = sqrt(1 - SS_res / SS_tot) (NaN if < 2 points)."""
    y = np.asarray(observed, float)
    if y.size < 2:
        return math.nan
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    if ss_tot <= 0:
        return math.nan
    return math.sqrt(max(0.0, 1.0 - float(np.sum((y - np.asarray(fitted, float)) ** 2)) / ss_tot))


def too_few_markers(obs, z_l: float) -> str | None:
    """Why the markers cannot identify both zones and the scatter at z_L, or None.

    Zone A needs 3 drawn markers and zone B 4; the drawn markers must span 3 draw steps
    (in fewer, every discharge lies in one or two intervals and sigma is not identified).
    """
    n_a = int((obs.drawn & (obs.z <= z_l)).sum())
    n_b = int((obs.drawn & (obs.z > z_l)).sum())
    if n_a < 3 or n_b < 4:
        return f"too few drawn markers: {n_a} in zone A (need 3), {n_b} in zone B (need 4)"
    n_steps_used = np.unique(obs.step[obs.drawn]).size
    if n_steps_used < 3:
        return f"the drawn markers lie in only {n_steps_used} draw step(s): the scatter is not identified"
    return None


def zone_correlations(obs, estimate: dict, z_l: float) -> tuple[float, float]:
    """``correlation_r`` of the drawn markers' ln(step midpoint) against the fitted ln Q0, in
    zone A (z <= z_L) and zone B: (r_A, r_B). ``obs`` is a ``MarkerObservations``."""
    p = TwoZoneParams(*(estimate[k] for k in FLOW_PARAMETERS), z_l=z_l, dip_deg=obs.dip_deg)
    y, fitted = obs.ln_midpoint(), log_discharge(obs.x, obs.z, p)
    in_a, in_b = obs.drawn & (obs.z <= z_l), obs.drawn & (obs.z > z_l)
    return correlation_r(y[in_a], fitted[in_a]), correlation_r(y[in_b], fitted[in_b])
