"""Discharged quantity Q0: the drawn amount at which a particle reaches the drawpoint.

Everything here is in log space. Along a trace the exponent of 1/P is constant, so
Eq. (9) integrates in closed form in both zones (derived in ``docs/theory.md``)::

    zone A (z0 <= z_l):  ln Q0 = a_A(z0) + k_A(z0) x0**2
    zone B (z0 >  z_l):  ln Q0 = logaddexp(a_L(z0) + k_L(z0) s0**2, a_B(z0) + k_B(z0) s0**2)

with ``s0 = x0 - u(z0)``, ``u(z) = (z - z_l) cot(theta)``. The first term of zone B is
Q_L (the trace's zone A part after it crosses z_l at ``x_L = s0 (z_l/z0)**(alpha1/2)``),
the second Q_B. All coefficients depend on the level only, so a grid costs one
coefficient evaluation per level (``level_coefficients``) and a few flops per cell.

Units: x, z in the parameters' length unit L; Q0 in L**2 (per unit model thickness).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pipeline.model.theory.params import TwoZoneParams

_LN_PI = np.log(np.pi)


class LevelCoefficients(NamedTuple):
    """Per-level factors of ln Q0 = logaddexp(a1 + k1 s**2, a2 + k2 s**2), s = x - u.

    In zone A, ``u = 0`` and ``a2 = -inf`` (a single term). Shapes follow ``z``.
    Units: u in L; a1, a2 in ln(L**2); k1, k2 in 1/L**2.
    """

    u: np.ndarray
    a1: np.ndarray
    k1: np.ndarray
    a2: np.ndarray
    k2: np.ndarray
    in_zone_b: np.ndarray


def log_prefactor(alpha: float, beta: float) -> float:
    """ln(2/(alpha+2) * sqrt(pi*beta)), the constant of Q0 in each zone [ln L**(2-alpha/2-1)]."""
    return float(np.log(2.0 / (alpha + 2.0)) + 0.5 * (_LN_PI + np.log(beta)))


def level_coefficients(z, params: TwoZoneParams) -> LevelCoefficients:
    """Factors of ln Q0 for particles starting at levels ``z`` > 0 [L].

    Zone B code runs only where some z exceeds z_l. Levels z <= 0 give NaN factors
    (``log_discharge`` handles z == 0 itself). At levels far below any marker k may
    overflow to inf: the true limit (Q0 -> inf off the axis).
    """
    z_in = np.asarray(z, dtype=float)
    z = z_in.reshape(-1)  # 1-D work arrays; the result takes z's shape again
    p = params
    in_b = z > p.z_l
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ln_z = np.log(np.where(z > 0.0, z, np.nan))
        # Zone A (docs/theory.md, Q0 in zone A): a = ln(2/(alpha+2) sqrt(pi beta)) + (alpha/2+1) ln z
        a1 = log_prefactor(p.alpha, p.beta) + (0.5 * p.alpha + 1.0) * ln_z
        k1 = np.exp(-p.alpha * ln_z) / p.beta
        u = np.zeros_like(ln_z)
        a2 = np.full_like(ln_z, -np.inf)
        k2 = np.zeros_like(ln_z)
        if np.any(in_b):
            ln_zl = np.log(p.z_l)
            lz = ln_z[in_b]
            p1 = 0.5 * p.alpha1 + 1.0
            u[in_b] = (z[in_b] - p.z_l) * p.cot_dip
            # Q_L: zone A closed form at (x_L, z_l) with x_L**2 = s0**2 (z_l/z0)**alpha1
            a1[in_b] = log_prefactor(p.alpha, p.beta) + (0.5 * p.alpha + 1.0) * ln_zl
            k1[in_b] = np.exp(p.alpha1 * (ln_zl - lz) - p.alpha * ln_zl) / p.beta
            # Q_B = f sqrt(pi beta1) 2/(alpha1+2) (z0**p1 - z_l**p1) exp(s0**2/(beta1 z0**alpha1));
            # z0**p1 - z_l**p1 = z0**p1 * (-expm1(p1 (ln z_l - ln z0))) keeps precision near z_l.
            a2[in_b] = (
                np.log(p.f)
                + log_prefactor(p.alpha1, p.beta1)
                + p1 * lz
                + np.log(-np.expm1(p1 * (ln_zl - lz)))
            )
            k2[in_b] = np.exp(-p.alpha1 * lz) / p.beta1
    return LevelCoefficients(*(v.reshape(z_in.shape) for v in (u, a1, k1, a2, k2, in_b)))


_BLOCK = 1 << 15  # cells per row block of a grid: its few temporaries (256 KiB each) stay in L2


def _is_grid(coeffs: LevelCoefficients, x: np.ndarray) -> bool:
    """Per-level factors of shape (n, 1) against one row of finite offsets x, (m,) or (1, m)."""
    u = coeffs.u
    return (u.ndim == 2 and u.shape[1] == 1 and all(np.shape(v) == u.shape for v in coeffs)
            and (x.ndim == 1 or (x.ndim == 2 and x.shape[0] == 1)) and x.size > 0
            and bool(np.isfinite(x).all()) and np.abs(x).max() < 1e150 and np.abs(u).max() < 1e150)


def _combine_grid(coeffs: LevelCoefficients, x: np.ndarray) -> np.ndarray:
    """``combine`` on a grid, bit for bit, in row blocks and in place.

    Zone A rows skip Q_B: numpy's logaddexp(t, -inf) is t + log1p(exp(-inf)) = t + 0.0
    (s**2 is finite, ``_is_grid``), so ``t + 0.0`` is the same double, signed zeros and NaN included.
    """
    u, a1, k1, a2, k2, in_b = coeffs
    xr = x.reshape(-1)
    n, m = u.shape[0], xr.size
    out = np.empty((n, m))
    rows = max(1, _BLOCK // m)
    s_buf, t_buf = np.empty((rows, m)), np.empty((rows, m))
    zone_b = in_b.reshape(-1)
    for start in range(0, n, rows):
        sl = slice(start, min(n, start + rows))
        k = sl.stop - sl.start
        s, t, o = s_buf[:k], t_buf[:k], out[sl]
        np.square(np.subtract(xr, u[sl], out=s), out=s)
        np.add(a1[sl], np.multiply(k1[sl], s, out=o), out=o)
        b = zone_b[sl]
        if b.all():
            np.logaddexp(o, np.add(a2[sl], np.multiply(k2[sl], s, out=t), out=t), out=o)
        elif b.any():
            ib, ia = np.flatnonzero(b), np.flatnonzero(~b)
            o[ib] = np.logaddexp(o[ib], a2[sl][ib] + k2[sl][ib] * s[ib])
            o[ia] += 0.0
        else:
            o += 0.0
    return out


def combine(coeffs: LevelCoefficients, x) -> np.ndarray:
    """ln Q0 at offsets ``x`` [L] from the coefficients of their levels (broadcasting).

    A grid (factors of shape (n, 1), one row of offsets) takes ``_combine_grid``: same values.
    """
    x = np.asarray(x, dtype=float)
    if _is_grid(coeffs, x):
        with np.errstate(invalid="ignore"):
            out = _combine_grid(coeffs, x)
            bad = np.isnan(out)
            if bad.any():  # as below
                s2 = np.square(x.reshape(-1) - coeffs.u)
                out = np.where(bad & (s2 == 0.0), np.logaddexp(coeffs.a1, coeffs.a2), out)
        return out
    s2 = np.square(x - coeffs.u)
    with np.errstate(invalid="ignore"):
        out = np.logaddexp(coeffs.a1 + coeffs.k1 * s2, coeffs.a2 + coeffs.k2 * s2)
        bad = np.isnan(out)
        if bad.any():  # k overflowed at a level so low that only s == 0 stays finite: inf * 0
            out = np.where(bad & (s2 == 0.0), np.logaddexp(coeffs.a1, coeffs.a2), out)
    return out


def log_discharge(x, z, params: TwoZoneParams) -> np.ndarray:
    """Natural log of the discharged quantity Q0 of a particle starting at (x, z).

    Parameters
    ----------
    x : horizontal offset from the drawpoint axis [L], array-like.
    z : height above the drawpoint [L], array-like; broadcast with ``x``.
    params : the model.

    Returns
    -------
    ln Q0 with Q0 in L**2 (per unit thickness), float64, broadcast shape of x and z.
    Q0 itself is never formed: ln Q0 stays finite far beyond 1e308.

    Edges: z == z_l belongs to zone A (ln Q0 is continuous there). At z == 0 the result
    is the limit: -inf on the axis (x == 0), +inf off it. z < 0 (outside the model) gives
    NaN. A vertical wall (dip 90) has u == 0 exactly.
    """
    x, z = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(z, dtype=float))
    out = combine(level_coefficients(z, params), x)
    at_drawpoint = z == 0.0
    if np.any(at_drawpoint):
        out = np.where(at_drawpoint, np.where(x == 0.0, -np.inf, np.inf), out)
    return out
