"""When does the data determine a parameter? The rule behind the check ``identified``.

Plain Python (no NumPy, no SciPy), so the tables that mark unidentified estimates load
nothing heavy. A flow parameter or sigma is identified when its relative standard error is
at most IDENTIFIED_REL_SE and its 95 % interval spans at most a factor IDENTIFIED_SPAN. The
exponents alpha and alpha1 are judged by their own SE: 0 is a value they may take (a zone
whose width does not grow with height), where a relative SE means nothing; on clean
simulated data alpha1 = 0.05-0.6 came with SEs of 0.13-0.18 (relative SEs up to 3.8). A
contamination share is judged by its interval (an estimate of 0 is fine).
"""

from __future__ import annotations

import math

FLOW_PARAMETERS = ("alpha", "beta", "alpha1", "beta1", "f")
CONTAMINATION = ("p_misread", "p_lost")
IDENTIFIED_REL_SE = 0.5
IDENTIFIED_SPAN = 10.0  # ratio of a 95 % interval's ends
EXPONENTS = ("alpha", "alpha1")
IDENTIFIED_EXPONENT_SE = 0.5
CONTAMINATION_SPAN = 0.2  # width of a contamination share's 95 % interval


def _finite(v) -> bool:
    return v is not None and math.isfinite(v)


def parameter_problem(name: str, value, se, low, high) -> str | None:
    """Why one estimate is not identified, e.g. "SE 2.0× its value"; None when it is (or
    when there is no estimate)."""
    if not _finite(value):
        return None
    if name in CONTAMINATION:
        if not (_finite(low) and _finite(high)) or high - low > CONTAMINATION_SPAN:
            return f"95 % interval {low:.3g}-{high:.3g}"
        return None
    if not (_finite(se) and value > 0):
        return "no standard error"
    if name in EXPONENTS:
        return f"SE {se:.3g} (above {IDENTIFIED_EXPONENT_SE:g})" if se > IDENTIFIED_EXPONENT_SE else None
    if se / value > IDENTIFIED_REL_SE:
        return f"SE {se / value:.1f}× its value"
    if not (_finite(high) and _finite(low) and low > 0) or high / low > IDENTIFIED_SPAN:
        span = high / low if _finite(low) and low > 0 and _finite(high) else math.inf
        return f"95 % interval spans a factor {span:.3g}"
    return None


def unidentified(estimate: dict, se: dict, ci_low: dict, ci_high: dict) -> dict[str, str]:
    """{parameter: why} of the flow parameters, sigma and contamination shares the data do
    not determine."""
    out = {}
    for name in (*FLOW_PARAMETERS, "sigma", *CONTAMINATION):
        if name in estimate:
            why = parameter_problem(name, estimate[name], se.get(name, math.nan), ci_low.get(name, math.nan),
                                    ci_high.get(name, math.nan))
            if why:
                out[name] = why
    return out
