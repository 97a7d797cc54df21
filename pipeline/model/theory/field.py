"""Density P and velocity field per unit draw rate (Eqs. 1-6).

Units: x, z in L; P in 1/L (zone A integrates to 1 over x, zone B to 1/f);
velocities in L per unit drawn area (i.e. per unit draw rate q = 1 in L**2/time).
"""

from __future__ import annotations

import numpy as np

from pipeline.model.theory.params import TwoZoneParams

_LN_PI = np.log(np.pi)


def _offset_and_zone(x, z, params: TwoZoneParams):
    x, z = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(z, dtype=float))
    in_b = z > params.z_l
    s = np.where(in_b, x - (z - params.z_l) * params.cot_dip, x)
    return x, z, s, in_b


def log_density(x, z, params: TwoZoneParams) -> np.ndarray:
    """ln P(x, z), Eq. (1) for z <= z_l and Eq. (2) above [ln(1/L)]; NaN for z <= 0."""
    p = params
    x, z, s, in_b = _offset_and_zone(x, z, p)
    with np.errstate(divide="ignore", invalid="ignore"):
        ln_z = np.log(np.where(z > 0.0, z, np.nan))
        alpha = np.where(in_b, p.alpha1, p.alpha)
        ln_beta = np.where(in_b, np.log(p.beta1), np.log(p.beta))
        ln_width2 = ln_beta + alpha * ln_z  # ln(beta z**alpha)
        out = -np.square(s) * np.exp(-ln_width2) - 0.5 * (_LN_PI + ln_width2)
    return np.where(in_b, out - np.log(p.f), out)


def density(x, z, params: TwoZoneParams) -> np.ndarray:
    """P(x, z) [1/L], Eqs. (1) and (2). Underflows to 0 far off the flow axis."""
    return np.exp(log_density(x, z, params))


def trace_slope(x, z, params: TwoZoneParams) -> np.ndarray:
    """dx/dz = v_x / v_z along a particle trace [-] (Section 3.3).

    Zone A: alpha x / (2 z); zone B: cot(theta) + alpha1 s / (2 z). Exact even where
    P underflows, which is why traces never divide one velocity by the other.
    """
    p = params
    x, z, s, in_b = _offset_and_zone(x, z, p)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(in_b, p.cot_dip + p.alpha1 * s / (2.0 * z), p.alpha * x / (2.0 * z))


def velocity(x, z, params: TwoZoneParams, q: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(v_x, v_z) for a draw rate q [L**2/time]: v_z = -q P (Eq. 3), v_x = v_z dx/dz (Eqs. 5, 6)."""
    v_z = -q * density(x, z, params)
    return v_z * trace_slope(x, z, params), v_z
