"""Estimating the demarcation level z_L when the tests do not record it.

The fit's objective (-ln L for ``censored``, the sum of squares for ``paper``) is profiled
over candidate levels every half marker spacing between the second and the second-last
marker level, then refined by a bounded scalar search around the best candidate. For the
likelihood, the 95 % profile interval is the set of candidates within chi2(1, 0.95)/2 of
the minimum.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.optimize import minimize_scalar

from pipeline.fits.observations import MarkerObservations
from pipeline.fits.result import FitResult

HALF_CHI2_95 = 1.920729410347062  # chi2(1).ppf(0.95) / 2

_NO_FIT = 1e100  # objective of a candidate whose fit failed: finite, so the scalar search can compare

Fitter = Callable[[MarkerObservations, float, dict | None], FitResult]


def candidate_levels(obs: MarkerObservations) -> np.ndarray:
    """Candidate z_L [U]: every half level spacing from the 2nd to the 2nd-last level."""
    levels = obs.levels()
    if levels.size < 4:
        return levels[1:-1] if levels.size > 2 else levels
    spacing = float(np.median(np.diff(levels)))
    return np.arange(levels[1], levels[-2] + 0.25 * spacing, 0.5 * spacing)


def estimate_z_l(obs: MarkerObservations, fit: Fitter) -> tuple[FitResult, np.ndarray, np.ndarray]:
    """Best fit over z_L, with the profile (candidates, objective) it was chosen from.

    ``fit(obs, z_l, start)`` is one of the methods; each candidate starts from the
    previous candidate's estimates. The returned result has ``z_l_source = "estimated"``.
    """
    candidates = candidate_levels(obs)
    results: dict[float, FitResult] = {}
    start = None

    def objective(z_l: float) -> float:
        nonlocal start
        res = fit(obs, float(z_l), start)
        results[float(z_l)] = res
        if res.usable:
            start = res.estimate
            return res.objective
        return _NO_FIT

    profile = np.array([objective(c) for c in candidates])
    profile[profile >= _NO_FIT] = np.inf
    if not np.isfinite(profile).any():
        best = results[float(candidates[0])] if candidates.size else fit(obs, float(np.median(obs.z)), None)
        best.z_l_source = "estimated"
        best.message = f"no candidate z_L gave a fit; {best.message}"
        return best, candidates, profile
    i = int(np.nanargmin(profile))
    step = 0.5 * float(np.median(np.diff(candidates))) if candidates.size > 1 else 0.0
    if step > 0:
        lo, hi = candidates[max(i - 1, 0)], candidates[min(i + 1, candidates.size - 1)]
        minimize_scalar(objective, bounds=(lo, hi), method="bounded", options=dict(xatol=0.1 * step, maxiter=12))
    z_best = min((z for z, r in results.items() if r.usable), key=lambda z: results[z].objective)
    best = results[z_best]
    best.z_l_source = "estimated"
    if best.method in ("censored", "robust"):  # likelihood methods
        best.z_l_low, best.z_l_high = _profile_bracket(results, best.objective)
    return best, candidates, profile


def _profile_bracket(results: dict[float, FitResult], minimum: float) -> tuple[float, float]:
    """The evaluated levels just outside the region within HALF_CHI2_95 of the minimum.

    The true profile interval lies inside this bracket (assuming one dip in the profile).
    """
    z = np.array(sorted(results))
    obj = np.array([results[v].objective if results[v].usable else np.inf for v in z])
    inside = np.flatnonzero(obj - minimum <= HALF_CHI2_95)
    lo, hi = max(inside.min() - 1, 0), min(inside.max() + 1, z.size - 1)
    return float(z[lo]), float(z[hi])
