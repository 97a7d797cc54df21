"""What a fit's status says: the named checks a fit must pass to be ``ok``.

Each check returns None when it holds, else a short reason. ``converged``: the Newton
decrement g' H^-1 g on the optimiser's (log) parameters is below CONVERGED_DECREMENT, i.e.
one more Newton step would gain less than that in ln L (or, without a usable H, the
largest gradient component is below GRADIENT_TOL). ``information``: the observed
information is positive definite. ``moved``: the estimates left the generic start.
``bounds``: no estimate within WALL (in ln) of an edge of PLAUSIBLE (or at the top of the
contamination range); a coordinate held there by the gradient is left out of ``converged``.
``scatter``: sigma lies in SCATTER_RANGE, the scatter of ln discharge a scaled draw model
can give. ``identified``: every flow parameter and sigma is determined by the data
(``pipeline.model.identification``: the rule and its limits). The checks of the model itself,
``residuals`` (structure left in the quantile residuals) and ``walls`` (the IEZ beyond the
ore body's walls), are made by the analysis (``pipeline.analysis``) and recorded with
``add_failed_check``.
"""

from __future__ import annotations

import numpy as np

from pipeline.model.fits.result import CONTAMINATION, outside_plausible
from pipeline.model.identification import unidentified

CHECKS = ("converged", "information", "moved", "bounds", "scatter", "identified")
MODEL_CHECKS = ("residuals", "walls")  # judged by the analysis, on the pooled fits

CONVERGED_DECREMENT = 1e-3  # [ln L]
GRADIENT_TOL = 1e-3
MOVED_TOL = 1e-4  # [ln of each parameter]
SCATTER_RANGE = (0.01, 1.0)  # sigma [ln discharge]: outside, the model does not describe the data
WALL = 0.05  # [ln]: an estimate this close to an edge of PLAUSIBLE sits at a bound
CONTAMINATION_MAX = 0.45  # p_m, p_l above this sit at the upper end of their range (0.5)


def converged(grad, hess) -> str | None:
    grad = np.asarray(grad, float)
    if not np.all(np.isfinite(grad)):
        return "gradient not finite"
    try:
        if np.all(np.isfinite(hess)) and np.linalg.eigvalsh(hess).min() > 0:
            dec = float(grad @ np.linalg.solve(hess, grad))
            return None if dec < CONVERGED_DECREMENT else f"Newton decrement {dec:.2g} >= {CONVERGED_DECREMENT:g}"
    except np.linalg.LinAlgError:
        pass
    big = float(np.max(np.abs(grad))) if grad.size else 0.0
    return None if big < GRADIENT_TOL else f"largest gradient component {big:.2g} >= {GRADIENT_TOL:g}"


def information(hess) -> str | None:
    hess = np.asarray(hess, float)
    if not np.all(np.isfinite(hess)):
        return "observed information not finite"
    lam = np.linalg.eigvalsh(hess)
    if lam.min() <= 1e-12 * max(abs(lam.max()), 1.0):
        return "observed information not positive definite"
    return None


def moved(estimate: dict, start: dict) -> str | None:
    keys = [k for k in start if k in estimate and np.isfinite(estimate[k]) and start[k] > 0]
    if keys and all(abs(np.log(estimate[k] / start[k])) < MOVED_TOL for k in keys):
        return "estimates did not leave the start values"
    return None


def pinned(log_x, grad, lower, upper) -> np.ndarray:
    """Coordinates held at an edge of the box by a gradient (of -ln L) pushing outwards:
    there the optimum is the edge, so the ``converged`` test leaves them out (and
    ``bounds`` reports them)."""
    log_x, grad = np.asarray(log_x, float), np.asarray(grad, float)
    return ((log_x - lower < WALL) & (grad > 0)) | ((upper - log_x < WALL) & (grad < 0))


def bounds(estimate: dict) -> str | None:
    names = outside_plausible(estimate, margin=WALL)
    names += [k for k in CONTAMINATION if estimate.get(k, 0.0) > CONTAMINATION_MAX]
    return f"at a bound: {', '.join(names)}" if names else None


def scatter(sigma: float) -> str | None:
    lo, hi = SCATTER_RANGE
    if not (np.isfinite(sigma) and lo <= sigma <= hi):
        return f"sigma {sigma:.3g} outside {lo:g}..{hi:g}"
    return None


def identified(estimate: dict, se: dict, ci_low: dict, ci_high: dict) -> str | None:
    """The ``identified`` check: e.g. "beta1 not identified: SE 2.0× its value"; None when
    every parameter is determined."""
    problems = unidentified(estimate, se, ci_low, ci_high)
    return "; ".join(f"{k} not identified: {v}" for k, v in problems.items()) or None


def run_checks(*, grad, hess, estimate: dict, start: dict, se: dict | None = None, ci_low: dict | None = None,
               ci_high: dict | None = None) -> dict[str, str]:
    """{check name: reason} of the checks that failed, in CHECKS order (``identified`` when
    the uncertainties are given)."""
    reasons = dict(converged=converged(grad, hess), information=information(hess),
                   moved=moved(estimate, start), bounds=bounds(estimate),
                   scatter=scatter(estimate.get("sigma", np.nan)),
                   identified=None if se is None else identified(estimate, se, ci_low or {}, ci_high or {}))
    return {k: reasons[k] for k in CHECKS if reasons[k] is not None}


def add_failed_check(result, name: str, reason: str, *, replace: bool = True) -> None:
    """Record a failed check on a fit (in place): ``suspect``, the check named in
    ``checks_failed`` and its reason in the message. A failed fit stays failed; a check
    already recorded is replaced (``replace``) or given the further reason."""
    if not result.usable:
        return
    parts = [p for p in result.message.split("; ") if p and not (replace and (
        p.startswith(f"{name}: ") or (name in _SELF_NAMED and _SELF_NAMED[name](p))))]
    result.checks_failed = tuple(c for c in result.checks_failed if c != name) + (name,)
    result.status = "suspect"
    result.message = "; ".join([*parts, reason if name in _SELF_NAMED else f"{name}: {reason}"])


#: Checks whose reasons say what they are (no "name: " before them in a message), and how
#: to tell their parts of a message.
_SELF_NAMED = {"bounds": lambda part: part.startswith("at a bound"),
               "identified": lambda part: " not identified: " in part}


#: What an optimiser's stop (SciPy's ``minimize`` and ``least_squares`` messages, matched in
#: lower case) means for a fit that did not converge: the one translation, so that no raw
#: optimiser text reaches a stored message.
OPTIMISER_STOPS = (
    ("precision loss", "the optimiser could gain nothing more within the likelihood's rounding, short of the "
                       "optimum"),
    ("maximum number of iterations", "the optimiser ran out of iterations before the optimum"),
    ("nan result", "the likelihood was not a number where the optimiser stepped"),
    ("maximum number of function evaluations", "the optimiser ran out of function evaluations before the optimum"),
)
UNKNOWN_STOP = "the optimiser stopped early, short of the optimum"


def optimiser_stop(message: str, converged: bool) -> str:
    """What an optimiser's stop ``message`` means for the user: nothing ('') when the fit's
    own test says it converged (a precision-loss stop at a small gradient is the optimum
    found to within the likelihood's precision), else what was left undone."""
    if converged:
        return ""
    text = (message or "").lower()
    return next((meaning for key, meaning in OPTIMISER_STOPS if key in text), UNKNOWN_STOP)


def status_of(failed_checks: dict[str, str]) -> tuple[str, str]:
    """(status, message): ``ok`` with no message, else ``suspect`` with the reasons."""
    if not failed_checks:
        return "ok", ""
    return "suspect", "; ".join(v if k in _SELF_NAMED else f"{k}: {v}" for k, v in failed_checks.items())
