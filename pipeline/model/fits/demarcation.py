"""Estimating the demarcation level z_L when the tests do not record it: the profile likelihood.

The fit's objective (-ln L for ``censored`` and ``robust``, the sum of squares for
``paper``) is profiled over the whole admissible range of z_L: a grid every quarter of the
marker level spacing from the lowest to the highest marker level (a level where the
markers cannot identify both zones is not admissible: its fit fails and it is left out),
then refined by a bounded scalar search around the best grid point. A fit at one z_L can
stop at a local optimum (zone B's parameters trade off, and beta1 runs to its bound), so
each grid point keeps the best of several starts: the optimum of its lower neighbour (a
walk up the grid), of its upper neighbour (a walk down), the method's own fresh start
where the neighbours' starts do not give an ``ok`` fit or leave a bump in the profile, and
any starts the caller adds (``starts``, e.g. the optimum of a nested law). The optimiser's
fresh and added starts are spent where they can matter: at levels whose profile lies
within NEAR of the best (or beside one that does). The profile is therefore the global
optimum at each level as far as these starts reach it.

For the likelihood methods, z_L's 95 % interval is the set of levels whose profile -ln L
lies within chi2(1, 0.95)/2 of its minimum (crossings interpolated between grid points).
When that set is not one piece the fit reports its hull and says the profile is
multimodal. The other parameters' intervals carry z_L's uncertainty: the profile
likelihood, normalised over z_L (each evaluated level weighted by the span it stands
for), weights each level's fit; a parameter's variance is the weighted mean of its
variance at each level plus the weighted spread of its estimates about the best one (law
of total variance, on the log scale for the positive parameters, on the natural scale for
the contamination probabilities).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.optimize import minimize_scalar

from pipeline.model.fits.observations import MarkerObservations
from pipeline.model.fits.result import CONTAMINATION, HALF_CHI2_95, Z95, FitResult

Fitter = Callable[[MarkerObservations, float, dict | None], FitResult]
LIKELIHOOD_METHODS = ("censored", "robust")
GRID_STEP = 0.25  # of the median marker level spacing: the profile's grid
BUMP = 0.5  # [objective]: a grid point this far above both neighbours' line is refitted afresh
_NO_FIT = 1e100  # objective of a level whose fit failed: finite, so the scalar search can compare


def better_fit(a: FitResult | None, b: FitResult) -> FitResult:
    """The better of two fits of one likelihood at one z_L: the lower objective, an ``ok`` one
    on a tie."""
    if a is None or not a.usable:
        return b
    if not b.usable:
        return a
    if b.objective < a.objective - 1e-9 or (b.ok and not a.ok and b.objective <= a.objective + 1e-9):
        return b
    return a


def candidate_levels(obs: MarkerObservations) -> np.ndarray:
    """The profile's grid [U]: every GRID_STEP of the level spacing from the lowest to the
    highest marker level (the levels themselves among them)."""
    levels = obs.levels()
    if levels.size < 3:
        return levels
    step = GRID_STEP * float(np.median(np.diff(levels)))
    return levels[0] + step * np.arange(int(np.floor((levels[-1] - levels[0]) / step + 1e-9)) + 1)


@dataclass(frozen=True)
class ProfileSet:
    """The z_L where the profile lies within ``threshold`` of its minimum."""

    pieces: tuple[tuple[float, float], ...]  # (low, high) of each connected piece, in order
    low: float  # the hull
    high: float
    open_low: bool = False  # the hull's end lies next to a level without a fit: the profile's
    open_high: bool = False  # crossing is unknown there, and the end is that level (conservative)

    @property
    def multimodal(self) -> bool:
        return len(self.pieces) > 1

    def describe(self, unit: str) -> str:
        return ", ".join(f"{a:.3g}-{b:.3g}" for a, b in self.pieces) + f" {unit}"


def profile_set(z, objective, minimum: float | None = None, threshold: float = HALF_CHI2_95) -> ProfileSet:
    """Where the profile ``objective`` (at levels ``z``) lies within ``threshold`` of
    ``minimum`` (default: its own minimum), crossings interpolated linearly; a piece that
    reaches an end of the evaluated range ends there.

    Non-finite values are levels without a fit: they say nothing about the profile. Between
    fitted levels they are passed over (the crossing is interpolated between the fitted
    ones); beyond the last fitted level at either end, a piece that reaches it runs on to
    the nearest level without a fit, since the profile may stay low up to there
    (``open_low``/``open_high`` say so for the hull)."""
    z, obj = np.asarray(z, float), np.asarray(objective, float)
    order = np.argsort(z)
    z, obj = z[order], obj[order]
    finite = np.isfinite(obj)
    if not finite.any():
        return ProfileSet((), float("nan"), float("nan"))
    below, above = z[:np.argmax(finite)], z[z.size - np.argmax(finite[::-1]):]  # unfitted ends
    z, obj = z[finite], obj[finite]
    d = obj - (float(np.min(obj)) if minimum is None else float(minimum))
    inside = d <= threshold
    pieces = []
    i = 0
    while i < z.size:
        if not inside[i]:
            i += 1
            continue
        j = i
        while j + 1 < z.size and inside[j + 1]:
            j += 1
        lo = z[i] if i == 0 else _crossing(z[i - 1], z[i], d[i - 1], d[i], threshold)
        hi = z[j] if j == z.size - 1 else _crossing(z[j + 1], z[j], d[j + 1], d[j], threshold)
        pieces.append((float(lo), float(hi)))
        i = j + 1
    if not pieces:
        return ProfileSet((), float("nan"), float("nan"))
    open_low = bool(inside[0] and below.size)
    open_high = bool(inside[-1] and above.size)
    if open_low:
        pieces[0] = (float(below[-1]), pieces[0][1])
    if open_high:
        pieces[-1] = (pieces[-1][0], float(above[0]))
    return ProfileSet(tuple(pieces), pieces[0][0], pieces[-1][1], open_low, open_high)


def _crossing(z_out, z_in, d_out, d_in, threshold) -> float:
    """Where the line from (z_in, d_in <= threshold) to (z_out, d_out > threshold) crosses it."""
    return float(z_in + (z_out - z_in) * (threshold - d_in) / (d_out - d_in))


WARM_SPAN = 100.0  # [objective]: a warm profile covers the levels where the warm one lay this close to its best


def estimate_z_l(obs: MarkerObservations, fit: Fitter, *, starts: list[dict] | None = None,
                 warm: dict[float, dict] | None = None, warm_objective: dict[float, float] | None = None
                 ) -> tuple[FitResult, np.ndarray, np.ndarray]:
    """Best fit over z_L, with the profile (levels, objective) it was chosen from.

    ``warm_objective``: the warm profile's objective per level; the profile then covers the
    levels where that lay within WARM_SPAN of its best, and the whole grid when its own
    best lands at an end of them (so a fold can still find another optimum than the pool's).
    """
    grid = candidate_levels(obs)
    if warm and warm_objective:
        best_warm = min(warm_objective.values())
        kept = [v for v, o in warm_objective.items() if o <= best_warm + WARM_SPAN]
        margin = 2 * float(np.min(np.diff(grid))) if grid.size > 1 else 0.0  # two grid steps beyond them
        inside = (grid >= min(kept) - margin - 1e-9) & (grid <= max(kept) + margin + 1e-9)
        if inside.sum() >= 3 and not inside.all():
            found = _estimate_on(obs, fit, grid[inside], starts, warm)
            z = found[0].z_l
            step = float(np.min(np.diff(grid)))
            at_end = (z <= grid[inside][0] + step and grid[0] < grid[inside][0]) or \
                     (z >= grid[inside][-1] - step and grid[-1] > grid[inside][-1])
            if not at_end:
                return found
    return _estimate_on(obs, fit, grid, starts, warm)


def _estimate_on(obs: MarkerObservations, fit: Fitter, grid: np.ndarray, starts: list[dict] | None,
                 warm: dict[float, dict] | None) -> tuple[FitResult, np.ndarray, np.ndarray]:
    """Best fit over z_L on ``grid``, with the profile (levels, objective) it was chosen from.

    ``fit(obs, z_l, start)`` is one of the methods. ``starts``: further start estimates
    tried at every grid level. ``warm``: start estimates per grid level (a profile of the
    same scheme already made, e.g. the pooled one for a held-out fold): each level starts
    there and the walks run only where that gives no ``ok`` fit. The result has
    ``z_l_source = "estimated"``, ``z_l_low``/``z_l_high`` (the likelihood methods) and
    ``z_l_profile``.
    """
    results: dict[float, FitResult] = {}
    warm = warm or None  # no warm levels (a pooled fit whose z_L was given): a cold profile

    def attempt(z: float, start: dict | None) -> FitResult:
        z = float(z)
        res = fit(obs, z, start)
        results[z] = better_fit(results.get(z), res)
        return results[z]

    def start_of(z: float) -> dict | None:
        r = results.get(float(z))
        return r.estimate if r is not None and r.usable else None

    if not getattr(fit, "uses_start", True):  # a method that starts itself the same way at every level
        warm, starts = {float(z): None for z in grid}, None
    if warm:
        near = 0.5 * float(np.min(np.diff(grid))) if grid.size > 1 else np.inf
        for z in grid:
            attempt(z, _nearest(warm, float(z), near))
    todo = [] if not getattr(fit, "uses_start", True) else \
        [z for z in grid if warm is None or not (results[float(z)].ok or not _near_best(results, float(z)))]
    if todo:
        previous = None  # up the grid, each from the one below
        for z in todo:
            attempt(z, start_of(previous) if previous is not None else None)
            previous = z if results[float(z)].usable else previous
        following = None  # down the grid near the best, each from the one above where that is another start
        for z in reversed(todo):
            if following is not None and _near_best(results, z) and _differ(start_of(following), start_of(z)):
                attempt(z, start_of(following))
            following = z if results[float(z)].usable else following
    for extra in starts or ():
        for z in grid:
            if _near_best(results, float(z)):
                attempt(z, extra)
    improved = []
    for z in _needing_a_fresh_start(grid, results) if getattr(fit, "uses_start", True) else ():
        if _near_best(results, z):
            before = results[z].objective if results[z].usable else np.inf
            if attempt(z, None).objective < before - 1e-6:
                improved.append(z)
    _spread(grid, results, attempt, improved)
    usable = [z for z, r in results.items() if r.usable]
    if not usable:
        best = results[float(grid[0])] if grid.size else fit(obs, float(np.median(obs.z)), None)
        best.z_l_source = "estimated"
        best.message = f"no z_L in the markers' range gave a fit; {best.message}"
        return best, grid, np.full(grid.size, np.inf)
    _refine(obs, fit, grid, results, attempt)
    z_best = min((z for z, r in results.items() if r.usable), key=lambda z: results[z].objective)
    best = results[z_best]
    best.z_l_source = "estimated"
    z_all, obj_all = _profile(results)
    best.z_l_profile = (tuple(map(float, z_all)), tuple(map(float, obj_all)))
    best.z_l_profile_estimates = {z: dict(r.estimate) for z, r in results.items() if r.usable}
    if best.method in LIKELIHOOD_METHODS:
        found = profile_set(z_all, obj_all, best.objective)
        best.z_l_low, best.z_l_high = found.low, found.high
        notes = []
        if found.multimodal:
            notes.append(f"z_L profile multimodal: within chi2(1, 0.95)/2 of its best at {found.describe(obs.unit)} "
                         f"(the interval is their hull)")
        for is_open, side, end in ((found.open_low, "below", found.low), (found.open_high, "above", found.high)):
            if is_open:
                notes.append(f"z_L interval open {side}: the profile is still near its best next to a level without a "
                             f"fit ({end:.3g} {obs.unit}: too few markers in a zone, or no convergence), so the "
                             "interval runs to it")
        for note in notes:
            best.message = f"{best.message}; {note}" if best.message else note
        widen_for_z_l(best, results)
    return best, z_all, obj_all


#: Checks whose failure says the optimiser, not the data, may be at fault: refitted afresh.
_START_CHECKS = ("converged", "information", "moved")


NEAR = 20.0  # [objective]: levels this close to the best (or next to one that is) get every start


def _near_best(results: dict[float, FitResult], z: float) -> bool:
    """Whether level ``z`` or a grid neighbour lies within NEAR of the best objective so far:
    only there can another optimum change the estimate or its interval."""
    usable = sorted((v, r.objective) for v, r in results.items() if r.usable)
    if not usable:
        return True
    best = min(o for _, o in usable)
    levels = [v for v, _ in usable]
    i = int(np.searchsorted(levels, z))
    around = [o for v, o in usable[max(i - 1, 0):i + 2]]
    return min(around) <= best + NEAR


START_DISTANCE = 0.05  # [ln]: starts closer than this in every parameter lead to the same optimum


def _differ(a: dict | None, b: dict | None) -> bool:
    """Whether start ``a`` is another start than the optimum ``b`` (None: ``b`` has none)."""
    if a is None:
        return False
    if b is None:
        return True
    keys = [k for k in a if k in b and np.isfinite(a[k]) and np.isfinite(b[k]) and a[k] > 0 and b[k] > 0]
    return any(abs(np.log(a[k] / b[k])) > START_DISTANCE for k in keys)


SPREAD_GAIN = 1e-3  # [objective]: a neighbour's start that gains less than this is not spread further


def _spread(grid: np.ndarray, results: dict[float, FitResult], attempt, improved: list[float]) -> None:
    """From each level a fresh start improved, start its grid neighbours (near the best) from
    its optimum, and so on while that improves them: a run of levels that the walks carried
    into a worse optimum is led back to the better one."""
    levels = [float(v) for v in grid]
    where = {v: i for i, v in enumerate(levels)}
    tried: set[tuple[float, float]] = set()  # (from, to): each neighbour start once
    while improved:
        better = []
        for z in improved:
            i = where.get(float(z))
            if i is None:
                continue
            for j in (i - 1, i + 1):
                if 0 <= j < len(levels) and (z, levels[j]) not in tried and _near_best(results, levels[j]):
                    nb = levels[j]
                    tried.add((z, nb))
                    before = results[nb].objective if results[nb].usable else np.inf
                    if attempt(nb, results[float(z)].estimate).objective < before - SPREAD_GAIN:
                        better.append(nb)
        improved = better


def _nearest(starts: dict[float, dict | None], z: float, within: float) -> dict | None:
    """The start given for the level nearest ``z`` (within ``within``), else None."""
    if not starts:
        return None
    level = min(starts, key=lambda v: abs(v - z))
    return starts[level] if abs(level - z) <= within else None


def _needing_a_fresh_start(grid: np.ndarray, results: dict[float, FitResult]) -> list[float]:
    """Grid levels whose fit failed or failed an optimiser's check, or lies BUMP above the
    line through its neighbours (a start the neighbours gave that led to a local optimum)."""
    z = [float(v) for v in grid]
    obj = np.array([results[v].objective if results[v].usable else np.inf for v in z])
    out = []
    for i, v in enumerate(z):
        if not results[v].usable or set(results[v].checks_failed) & set(_START_CHECKS):
            out.append(v)
        elif 0 < i < len(z) - 1 and np.isfinite(obj[i - 1]) and np.isfinite(obj[i + 1]):
            t = (v - z[i - 1]) / (z[i + 1] - z[i - 1])
            if obj[i] > (1 - t) * obj[i - 1] + t * obj[i + 1] + BUMP:
                out.append(v)
    return out


def _refine(obs, fit, grid, results, attempt) -> None:
    """A bounded scalar search between the best grid level's neighbours, each evaluation
    started from the nearest level already fitted."""
    z_grid = [float(v) for v in grid if results[float(v)].usable]
    if len(z_grid) < 2:
        return
    i = int(np.argmin([results[v].objective for v in z_grid]))
    lo, hi = z_grid[max(i - 1, 0)], z_grid[min(i + 1, len(z_grid) - 1)]

    def objective(z: float) -> float:
        near = min((v for v, r in results.items() if r.usable), key=lambda v: abs(v - z))
        res = attempt(z, results[near].estimate)
        return res.objective if res.usable else _NO_FIT

    step = (hi - lo) / 2
    if step > 0:
        minimize_scalar(objective, bounds=(lo, hi), method="bounded", options=dict(xatol=0.05 * step, maxiter=12))
    _toward_failed_levels(grid, results, attempt)


EDGE_STEPS = 6  # bisections towards a level without a fit: to 1/64 of a grid step


def _toward_failed_levels(grid, results, attempt) -> None:
    """When the best level's grid neighbour has no fit (a zone left with too few markers),
    the profile may keep falling up to where the fits stop: bisect towards that neighbour
    while the fits there exist and improve, so the estimate is the best z_L that can be
    fitted, not the last grid point before the edge."""
    levels = [float(v) for v in grid]
    for direction in (+1, -1):
        best = min((z for z, r in results.items() if r.usable), key=lambda z: results[z].objective)
        beyond = [v for v in levels if (v - best) * direction > 1e-12]
        if not beyond:
            continue
        edge = min(beyond, key=lambda v: abs(v - best))
        if results[edge].usable:
            continue
        inside = best
        for _ in range(EDGE_STEPS):
            mid = 0.5 * (inside + edge)
            res = attempt(mid, results[inside].estimate)
            if not res.usable:
                edge = mid
            elif res.objective < results[inside].objective:
                inside = mid
            else:  # the profile rises again before the edge: the bounded search's optimum stands
                break


def _profile(results: dict[float, FitResult]) -> tuple[np.ndarray, np.ndarray]:
    z = np.array(sorted(results))
    obj = np.array([results[v].objective if results[v].usable else np.inf for v in z])
    return z, obj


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
