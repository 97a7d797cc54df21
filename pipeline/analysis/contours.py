"""The experimental IEZ by the discharged quantity method (the paper's §4), with censoring.

On each marker level, ln discharge is fitted as ``c0 + c2 s**2`` with s = x in zone A and
s = x - u(z) in zone B (what the model says it is), by maximum likelihood with the
markers' censoring and the scheme's scatter sigma. For a draw height H (a marker level)
the apex reached the drawpoint when exp(c0(H)) was drawn; on every lower level the IEZ
boundary is where ``c0 + c2 s**2`` equals that amount. Lengths in the observations' unit U.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from pipeline.model.fits.observations import MarkerObservations
from pipeline.model.stats.censored import censored_normal_loglik

MIN_DRAWN_PER_LEVEL = 3


@dataclass(frozen=True)
class LevelContours:
    """Per-level fits: ln Q = c0 + c2 (x - u)**2 at level z [U]; NaN where a level had too few data."""

    z: np.ndarray
    u: np.ndarray
    c0: np.ndarray  # ln U**2
    c2: np.ndarray  # 1 / U**2
    n_drawn: np.ndarray


@dataclass(frozen=True)
class IEZPoints:
    """IEZ boundary points for draw heights: rows (height, z, x_left, x_right, ln_q_f) [U]."""

    height: np.ndarray
    z: np.ndarray
    x_left: np.ndarray
    x_right: np.ndarray
    ln_q_f: np.ndarray  # ln of the drawn amount at which the apex of `height` was drawn [ln U**2]


def axis_offset(z, z_l: float, dip_deg: float) -> np.ndarray:
    """u(z) [U]: the flow axis, 0 up to z_l, then parallel to the wall."""
    cot = 0.0 if dip_deg == 90.0 else 1.0 / np.tan(np.radians(dip_deg))
    return np.where(np.asarray(z) > z_l, (np.asarray(z) - z_l) * cot, 0.0)


def _fit_level(s2, lo, hi, sigma):
    drawn = np.isfinite(hi)
    mid = np.log(0.5 * (np.exp(lo[drawn]) + np.exp(hi[drawn])))
    design = np.c_[np.ones(drawn.sum()), s2[drawn]]
    (c0, c2), *_ = np.linalg.lstsq(design, mid, rcond=None)
    start = np.array([c0, np.log(max(c2, 1e-6))])

    def nll(theta):
        c2 = np.exp(theta[1])
        ll, d_mu, _ = censored_normal_loglik(theta[0] + c2 * s2, sigma, lo, hi)
        return -ll, -np.array([d_mu.sum(), (d_mu * s2).sum() * c2])

    sol = minimize(nll, start, jac=True, method="BFGS")
    return (sol.x[0], np.exp(sol.x[1])) if np.all(np.isfinite(sol.x)) else (np.nan, np.nan)


def level_contours(obs: MarkerObservations, z_l: float, sigma: float) -> LevelContours:
    """Fit every marker level with at least MIN_DRAWN_PER_LEVEL drawn markers."""
    levels, level_of = obs.levels(), obs.level_index()
    u = axis_offset(levels, z_l, obs.dip_deg)
    c0 = np.full(levels.size, np.nan)
    c2 = np.full(levels.size, np.nan)
    n = np.zeros(levels.size, int)
    for i in range(levels.size):
        on = level_of == i
        n[i] = int((on & obs.drawn).sum())
        if n[i] >= MIN_DRAWN_PER_LEVEL and np.isfinite(sigma) and sigma > 0:
            with np.errstate(all="ignore"):
                c0[i], c2[i] = _fit_level(np.square(obs.x[on] - u[i]), obs.ln_lo[on], obs.ln_hi[on], sigma)
    return LevelContours(levels, u, c0, c2, n)


def experimental_iez(contours: LevelContours) -> IEZPoints:
    """IEZ points for every fitted level taken as a draw height, on all fitted levels below."""
    ok = np.isfinite(contours.c0) & np.isfinite(contours.c2) & (contours.c2 > 0)
    z, u, c0, c2 = contours.z[ok], contours.u[ok], contours.c0[ok], contours.c2[ok]
    rows = []
    for h_index, height in enumerate(z):
        ln_q_f = c0[h_index]
        below = np.arange(h_index + 1)
        gap = ln_q_f - c0[below]
        half = np.sqrt(np.where(gap >= 0, gap, np.nan) / c2[below])
        for j, w in zip(below, half):
            if np.isfinite(w):
                rows.append((height, z[j], u[j] - w, u[j] + w, ln_q_f))
    cols = np.array(rows, float).reshape(-1, 5).T
    return IEZPoints(*cols)


@dataclass(frozen=True)
class Agreement:
    """Experimental against theoretical IEZ for one draw height [U, U**2 ratio]."""

    height: float
    n_levels: int
    mean_distance: float  # mean |x_exp - x_theory| over both sides and the shared levels
    max_distance: float
    overlap: float  # area of intersection / area of union (1 = identical)


def agreement(height: float, z, exp_left, exp_right, th_left, th_right) -> Agreement:
    """Compare two outlines given on the same levels z (NaN where an outline has no point)."""
    z = np.asarray(z, float)
    order = np.argsort(z)
    z, el, er, tl, tr = (np.asarray(v, float)[order] for v in (z, exp_left, exp_right, th_left, th_right))
    both = np.isfinite(el) & np.isfinite(tl)
    if not both.any():
        return Agreement(height, 0, np.nan, np.nan, np.nan)
    d = np.abs(np.concatenate([el[both] - tl[both], er[both] - tr[both]]))
    e_w = np.where(np.isfinite(el), er - el, 0.0)
    t_w = np.where(np.isfinite(tl), tr - tl, 0.0)
    inter = np.where(both, np.clip(np.minimum(er, tr) - np.maximum(el, tl), 0.0, None), 0.0)
    union = e_w + t_w - inter
    area_union = np.trapezoid(union, z) if z.size > 1 else union.sum()
    area_inter = np.trapezoid(inter, z) if z.size > 1 else inter.sum()
    overlap = float(area_inter / area_union) if area_union > 0 else np.nan
    return Agreement(height, int(both.sum()), float(d.mean()), float(d.max()), overlap)
