"""How much of a set of material cells a drawn quantity has taken: cells, not bare points.

Each material point stands for a small cell (its mass, and its shape now: two edge vectors
``e1``, ``e2``). Across the cell ln Q0 is taken as linear, so the cell's ln Q0 is
``mu + a1 U1 + a2 U2`` with U1, U2 uniform on (-1/2, 1/2) and ``a = |grad ln Q0 . e|``:
the share of the cell drawn once Q has been drawn is that sum's distribution function at
ln Q, a piecewise quadratic (``cell_fraction``). Counting points whole instead makes the
drawn amount per increment jump with the lattice by tens of per cent; with cells it is
smooth to second order in the cell size.

``cumulative`` adds the cells' shares at many levels at once: each cell's distribution
function is sum_k w_k max(c - t_k, 0)**2 / 2 over four knots t_k (weights +-m/(a1 a2)),
so, knots sorted into the levels' bins, the totals follow from three running sums carried
from level to level (all relative to the nearest level, so nothing large cancels).

Units: ln Q0 and the levels in ln L**2; masses in L**2 (per unit thickness).
"""

from __future__ import annotations

import numpy as np

MIN_ASPECT = 0.02  # the smaller spread is held at >= 2 % of the larger (a cell is never a line)
MAX_SPREAD = 1.0  # ln Q0 is taken as linear across a cell only up to this spread (Q0 x e); larger: clipped
TINY = 1e-12


def spreads(a1, a2) -> tuple[np.ndarray, np.ndarray]:
    """The two spreads ordered (larger, smaller), at most MAX_SPREAD, the smaller >= MIN_ASPECT of the larger.

    Where ln Q0 bends within a cell (next to the drawpoint's level, where it runs to
    infinity off the axis) its gradient overstates the spread; clipping keeps such a cell
    from reaching far below its own ln Q0.
    """
    a = np.clip(np.maximum(np.abs(a1), np.abs(a2)), TINY, MAX_SPREAD)
    b = np.clip(np.minimum(np.abs(a1), np.abs(a2)), MIN_ASPECT * a, a)
    return a, b


def _r2(t):
    return 0.5 * np.square(np.maximum(t, 0.0))


def cell_fraction(c, mu, a, b) -> np.ndarray:
    """P(mu + a U1 + b U2 <= c), U uniform on (-1/2, 1/2), a >= b > 0 (from ``spreads``)."""
    y = np.asarray(c, float) - mu
    hi, lo = 0.5 * (a + b), 0.5 * (a - b)
    with np.errstate(over="ignore", invalid="ignore"):
        f = (_r2(y + hi) - _r2(y + lo) - _r2(y - lo) + _r2(y - hi)) / (a * b)
    return np.clip(np.where(y >= hi, 1.0, np.where(y <= -hi, 0.0, f)), 0.0, 1.0)


def cumulative(levels: np.ndarray, mu, a, b, weights: list[np.ndarray]) -> list[np.ndarray]:
    """sum_i weight_i * cell_fraction(level, mu_i, a_i, b_i) at each of the sorted ``levels``.

    One array per weight vector (e.g. mass, ore mass, current area), each of levels' size.
    Cells wholly below the first level count fully there; cells above the last are left out.
    """
    lv = np.asarray(levels, float)
    n = lv.size
    hi = 0.5 * (a + b)
    below = mu + hi <= lv[0]
    live = ~below & (mu - hi < lv[-1])
    out = [np.full(n, float(np.sum(w[below]))) for w in weights]
    if not live.any():
        return out
    m, aa, bb = mu[live], a[live], b[live]
    lo = 0.5 * (aa - bb)
    t = np.concatenate([m - 0.5 * (aa + bb), m - lo, m + lo, m + 0.5 * (aa + bb)])
    sign = np.repeat([1.0, -1.0, -1.0, 1.0], m.size)
    inv = np.tile(1.0 / (aa * bb), 4)
    j = np.searchsorted(lv, t, side="left")  # the first level >= t: where the knot starts counting
    keep = j < n
    t, j, base = t[keep], j[keep], (sign * inv)[keep]
    d = lv[j] - t  # >= 0, at most a bin wide (or the first level's distance)
    step = np.diff(lv, prepend=lv[0])  # level j - level j-1 (0 for the first)
    for k, w in enumerate(weights):
        wk = base * np.tile(w[live], 4)[keep]
        a0 = np.bincount(j, weights=wk, minlength=n)
        a1 = np.bincount(j, weights=wk * d, minlength=n)
        a2 = np.bincount(j, weights=0.5 * wk * d * d, minlength=n)
        s0 = np.cumsum(a0)
        s0_prev = np.concatenate([[0.0], s0[:-1]])
        s1 = np.cumsum(a1 + s0_prev * step)
        s1_prev = np.concatenate([[0.0], s1[:-1]])
        s2 = np.cumsum(a2 + s1_prev * step + 0.5 * s0_prev * step * step)
        out[k] = out[k] + s2
    return out
