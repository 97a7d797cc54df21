"""Estimating the demarcation level z_L when the tests do not record it.

The fit's objective (-ln L for ``censored``, the sum of squares for ``paper``) is profiled
over candidate levels every half marker spacing between the second and the second-last
marker level (every other one first, outwards from a first guess when there is one, then
the two beside the best of those), then refined by a bounded scalar search around the
best candidate.

For the likelihood methods, z_L's 95 % interval is where the profile crosses
chi2(1, 0.95)/2 above its minimum (interpolated between evaluated levels), and the other
parameters' intervals carry z_L's uncertainty: the profile likelihood, normalised over z_L
(each evaluated level weighted by the span it stands for), weights each level's fit; a
parameter's variance is the weighted mean of its variance at each level plus the weighted
spread of its estimates about the best one (law of total variance, on the log scale for
the positive parameters, on the natural scale for the contamination probabilities).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.optimize import minimize_scalar

from pipeline.model.fits.observations import MarkerObservations
from pipeline.model.fits.result import CONTAMINATION, HALF_CHI2_95, Z95, FitResult

_NO_FIT = 1e100  # objective of a candidate whose fit failed: finite, so the scalar search can compare

Fitter = Callable[[MarkerObservations, float, dict | None], FitResult]


def candidate_levels(obs: MarkerObservations) -> np.ndarray:
    """Candidate z_L [U]: every half level spacing from the 2nd to the 2nd-last level."""
    levels = obs.levels()
    if levels.size < 4:
        return levels[1:-1] if levels.size > 2 else levels
    spacing = float(np.median(np.diff(levels)))
    return np.arange(levels[1], levels[-2] + 0.25 * spacing, 0.5 * spacing)


def estimate_z_l(obs: MarkerObservations, fit: Fitter, guess: float | None = None
                 ) -> tuple[FitResult, np.ndarray, np.ndarray]:
    """Best fit over z_L, with the profile (candidates, objective) it was chosen from.

    ``fit(obs, z_l, start)`` is one of the methods. One candidate per marker level is
    fitted first, outwards from ``guess`` [U] when given, each starting from the estimates
    at the nearest level already fitted (the best of them afresh too when it is not ok:
    a neighbour's optimum can lead astray); then the half levels beside the best, and the
    scalar search. The result has ``z_l_source = "estimated"``.
    """
    candidates = candidate_levels(obs)
    results: dict[float, FitResult] = {}

    def objective(z_l: float, retry: bool = False) -> float:
        usable = [z for z, r in results.items() if r.usable]
        start = results[min(usable, key=lambda z: abs(z - z_l))].estimate if usable else None
        res = fit(obs, float(z_l), start)
        if retry and start is not None and not res.ok:
            fresh = fit(obs, float(z_l), None)
            if fresh.usable and (not res.usable or fresh.objective < res.objective):
                res = fresh
        results[float(z_l)] = res
        return res.objective if res.usable else _NO_FIT

    coarse = _coarse(candidates)
    if guess is not None and np.isfinite(guess) and coarse.size:
        _walk_outwards(coarse, int(np.argmin(np.abs(coarse - guess))), objective)
    else:
        for c in coarse:
            objective(c)
    if not any(r.usable for r in results.values()):
        best = results[float(candidates[0])] if candidates.size else fit(obs, float(np.median(obs.z)), None)
        best.z_l_source = "estimated"
        best.message = f"no candidate z_L gave a fit; {best.message}"
        return best, candidates, np.full(candidates.size, np.inf)
    z_coarse = min((z for z, r in results.items() if r.usable), key=lambda z: results[z].objective)
    i = int(np.argmin(np.abs(candidates - z_coarse)))
    if not results[z_coarse].ok:
        objective(z_coarse, retry=True)
    for j in (i - 1, i + 1):
        if 0 <= j < candidates.size and float(candidates[j]) not in results:
            objective(candidates[j])
    profile = np.array([results[float(c)].objective if float(c) in results and results[float(c)].usable else np.inf
                        for c in candidates])
    i = int(np.argmin(profile))
    step = 0.5 * float(np.median(np.diff(candidates))) if candidates.size > 1 else 0.0
    if step > 0:
        lo, hi = candidates[max(i - 1, 0)], candidates[min(i + 1, candidates.size - 1)]
        minimize_scalar(objective, bounds=(lo, hi), method="bounded", options=dict(xatol=0.1 * step, maxiter=12))
    z_best = min((z for z, r in results.items() if r.usable), key=lambda z: results[z].objective)
    best = results[z_best]
    best.z_l_source = "estimated"
    if best.method in LIKELIHOOD_METHODS:
        best.z_l_low, best.z_l_high = profile_interval(results, best.objective)
        widen_for_z_l(best, results)
    return best, candidates, profile


STOP_RISE = 50.0  # [objective]: a walk stops after two levels this far above the best so far


def _walk_outwards(levels: np.ndarray, first: int, objective) -> None:
    """Evaluate ``levels`` from index ``first`` outwards, alternating sides; a side stops
    after two consecutive levels that fail or lie STOP_RISE above the best so far."""
    best = objective(levels[first])
    for direction in (-1, 1):
        bad, i = 0, first + direction
        while 0 <= i < levels.size and bad < 2:
            value = objective(levels[i])
            best = min(best, value)
            bad = bad + 1 if value >= best + STOP_RISE else 0
            i += direction


LIKELIHOOD_METHODS = ("censored", "robust")


def _profile(results: dict[float, FitResult]) -> tuple[np.ndarray, np.ndarray]:
    z = np.array(sorted(results))
    obj = np.array([results[v].objective if results[v].usable else np.inf for v in z])
    return z, obj


def profile_interval(results: dict[float, FitResult], minimum: float) -> tuple[float, float]:
    """Where the profile -ln L rises HALF_CHI2_95 above ``minimum`` on either side of it,
    linearly interpolated between evaluated levels (the range's end if it never does)."""
    z, obj = _profile(results)
    d = obj - minimum
    i = int(np.argmin(d))
    lo = hi = None
    for j in range(i, 0, -1):
        if d[j - 1] > HALF_CHI2_95:
            lo = z[j - 1] + (z[j] - z[j - 1]) * (d[j - 1] - HALF_CHI2_95) / (d[j - 1] - d[j]) if np.isfinite(d[j - 1]) else z[j]
            break
    for j in range(i, z.size - 1):
        if d[j + 1] > HALF_CHI2_95:
            hi = z[j] + (z[j + 1] - z[j]) * (HALF_CHI2_95 - d[j]) / (d[j + 1] - d[j]) if np.isfinite(d[j + 1]) else z[j]
            break
    return float(z[0] if lo is None else lo), float(z[-1] if hi is None else hi)


def profile_weights(results: dict[float, FitResult]) -> tuple[np.ndarray, np.ndarray]:
    """(levels, weights): the normalised profile likelihood times the span of z_L each
    evaluated level stands for (half the distance to each neighbour)."""
    z, obj = _profile(results)
    span = np.gradient(z) if z.size > 1 else np.ones(1)
    with np.errstate(over="ignore", invalid="ignore"):
        w = np.where(np.isfinite(obj), np.exp(-(obj - np.nanmin(obj[np.isfinite(obj)]))), 0.0) * span
    return z, w / w.sum()


def widen_for_z_l(best: FitResult, results: dict[float, FitResult]) -> None:
    """Give ``best``'s standard errors and intervals z_L's share (in place)."""
    z, w = profile_weights(results)
    keep = w > 1e-6
    fits = [results[float(v)] for v in z[keep]]
    w = w[keep] / w[keep].sum()
    for name in list(best.estimate):
        value = best.estimate[name]
        if not np.isfinite(value):
            continue
        natural = name in CONTAMINATION
        scale = (lambda v: v) if natural else np.log
        values = np.array([f.estimate.get(name, np.nan) for f in fits], float)
        se = np.array([f.se.get(name, np.nan) for f in fits], float)
        se_scaled = se if natural else se / values
        ok = np.isfinite(values) & np.isfinite(se_scaled) & (natural or np.all(values > 0))
        if not ok.any():
            continue
        ww = w[ok] / w[ok].sum()
        with np.errstate(invalid="ignore", divide="ignore"):
            spread = scale(values[ok]) - scale(value)
        var = float(np.sum(ww * (se_scaled[ok] ** 2 + spread**2)))
        s = np.sqrt(var)
        if natural:
            best.se[name] = s
            best.ci_low[name] = max(0.0, value - Z95 * s)
            best.ci_high[name] = value + Z95 * s
        else:
            best.se[name] = value * s
            with np.errstate(over="ignore"):  # an unidentified parameter's interval is (0, inf)
                best.ci_low[name] = value * np.exp(-Z95 * s)
                best.ci_high[name] = value * np.exp(Z95 * s)


def _coarse(candidates: np.ndarray) -> np.ndarray:
    """Every other candidate level (all of them when there are few): the profile's first pass."""
    return candidates[::2] if candidates.size > 4 else candidates


def coarse_guess(obs: MarkerObservations, fit: Fitter) -> float | None:
    """The level, one per marker level, where ``fit`` (a cheap method) fits best; None if none fits."""
    objective = [(fit(obs, float(c), None), float(c)) for c in _coarse(candidate_levels(obs))]
    usable = [(r.objective, c) for r, c in objective if r.usable]
    return min(usable)[1] if usable else None
