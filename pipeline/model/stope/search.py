"""The structural parameters that serve a stope best: a grid of layouts, its Pareto front, the best.

Every combination of the search grid's sublevel intervals, drift offsets (one for every
drift) and cut-offs is tracked at the fitted parameters (``track.run_layout``, on a lattice
of at most ``SEARCH_RESOLUTION`` cells across the ore, no bands). A layout is on the Pareto
front when no other has at least its cumulative recovery and at most its cumulative
dilution (and, with grades, at least its metal recovery), one of them strictly. The best
layout for the dilution limit is the one with the highest cumulative recovery among those
within the limit (ties: the lower dilution); None when none is.

The number of sublevels and the ore body stay as the layout file says: a longer interval
mines more ore with the same drifts, and recovery and dilution, being ratios, compare.
Units: intervals and offsets in the layout's unit; the figures are fractions.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from pipeline.model.stope.layout import SearchGrid, StopeLayout
from pipeline.model.stope.track import run_layout
from pipeline.model.theory import TwoZoneParams

SEARCH_RESOLUTION = 32


@dataclass(frozen=True)
class Candidate:
    """One layout of the grid and its cumulative figures over all its sublevels."""

    interval: float
    offset: float
    cutoff: float
    recovery: float
    dilution: float
    metal_recovery: float | None
    reached: int  # sublevels whose draw reached the cut-off
    pareto: bool = False


@dataclass(frozen=True)
class Search:
    candidates: list[Candidate]
    best: int | None  # index into candidates
    dilution_limit: float
    resolution: int


def pareto_front(recovery: np.ndarray, dilution: np.ndarray, value: np.ndarray | None = None) -> np.ndarray:
    """Whether each point is non-dominated: no other has >= recovery, <= dilution (>= value), one strictly."""
    r, d = np.asarray(recovery, float), np.asarray(dilution, float)
    cols = [r, -d] + ([np.asarray(value, float)] if value is not None else [])
    m = np.column_stack(cols)  # larger is better in every column
    ge = np.all(m[None, :, :] >= m[:, None, :], axis=2)  # ge[i, j]: j at least as good as i everywhere
    gt = np.any(m[None, :, :] > m[:, None, :], axis=2)
    dominated = np.any(ge & gt, axis=1)
    return ~dominated & np.isfinite(m).all(axis=1)


def best_within(recovery: np.ndarray, dilution: np.ndarray, limit: float) -> int | None:
    """Index of the highest recovery with dilution <= limit (ties: lower dilution), or None."""
    ok = np.flatnonzero(np.asarray(dilution) <= limit)
    if ok.size == 0:
        return None
    order = sorted(ok, key=lambda i: (-recovery[i], dilution[i]))
    return int(order[0])


def search(layout: StopeLayout, params: TwoZoneParams, grid: SearchGrid, *,
           resolution: int | None = None) -> Search:
    """Track every layout of ``grid`` (``params`` in the layout's unit) and mark the front and the best."""
    res = min(layout.resolution, SEARCH_RESOLUTION) if resolution is None else resolution
    rows = []
    for h, off, cut in itertools.product(grid.interval, grid.offset, grid.cutoff):
        run = run_layout(layout.with_design(interval=h, offset=off, cutoff=cut), params, resolution=res,
                         exact=False, details=False, split=False)  # coarse, fast: layouts compared
        metal = run.metal_recovery_cum()
        rows.append(Candidate(h, off, cut, float(run.recovery_cum()[-1]), float(run.dilution_cum()[-1]),
                              None if metal is None else float(metal[-1]), sum(s.reached for s in run.sublevels)))
    r = np.array([c.recovery for c in rows])
    d = np.array([c.dilution for c in rows])
    v = None if rows[0].metal_recovery is None else np.array([c.metal_recovery for c in rows])
    front = pareto_front(r, d, v)
    rows = [Candidate(**{**c.__dict__, "pareto": bool(f)}) for c, f in zip(rows, front)]
    return Search(rows, best_within(r, d, grid.dilution_limit), grid.dilution_limit, res)


def chosen_layout(layout: StopeLayout, found: Search) -> StopeLayout | None:
    """The layout file's ore body with the best candidate's interval, offset and cut-off."""
    if found.best is None:
        return None
    c = found.candidates[found.best]
    return layout.with_design(interval=c.interval, offset=c.offset, cutoff=c.cutoff)


def describe(c: Candidate) -> str:
    metal = "" if c.metal_recovery is None or not math.isfinite(c.metal_recovery) else \
        f", metal recovery {c.metal_recovery:.3f}"
    return (f"H = {c.interval:g}, offset {c.offset:g}, cut-off {c.cutoff:g}: recovery {c.recovery:.3f}, "
            f"dilution {c.dilution:.3f}{metal}")
