"""Particle traces (Eqs. 7a, 7b) and the drawn funnel (Eq. 8), in closed form.

Along a trace ``x**2 / z**alpha`` is constant in zone A and ``s**2 / z**alpha1`` in zone B
(``s = x - u(z)``), so Eq. (7b)'s integral is ``x(z) = u(z) + s0 (z / z0)**(alpha1/2)``.
Units: lengths in L, drawn amounts in L**2 (per unit thickness).
"""

from __future__ import annotations

import numpy as np

from pipeline.model.theory.discharge import level_coefficients, log_prefactor
from pipeline.model.theory.params import TwoZoneParams


def trace_x(x0, z0, z, params: TwoZoneParams) -> np.ndarray:
    """Horizontal position at level ``z`` of the particle that started at (x0, z0) [L].

    Defined for 0 <= z <= z0 (NaN elsewhere); x -> 0 as z -> 0 (the drawpoint).
    """
    p = params
    x0, z0, z = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (x0, z0, z)))
    cot = p.cot_dip
    s0 = np.where(z0 > p.z_l, x0 - (z0 - p.z_l) * cot, x0)
    with np.errstate(divide="ignore", invalid="ignore"):
        # where the particle is when it crosses z_l (or its start, if it starts in A)
        x_l = np.where(z0 > p.z_l, s0 * (p.z_l / z0) ** (0.5 * p.alpha1), x0)
        z_a = np.minimum(z0, p.z_l)
        x_in_a = x_l * (z / z_a) ** (0.5 * p.alpha)  # Eq. (7a)
        x_in_b = (z - p.z_l) * cot + s0 * (z / z0) ** (0.5 * p.alpha1)  # Eq. (7b), closed
    x = np.where(z > p.z_l, x_in_b, x_in_a)
    valid = (z >= 0.0) & (z <= z0) & (z0 > 0.0)
    return np.where(valid, x, np.nan)


def _level_after(z_top, p_exp, ln_drawn, ln_segment_full):
    """Level reached on a segment whose full closed-form integral from 0 is exp(ln_segment_full).

    Within one zone the drawn amount from z up to z_top is K (z_top**p - z**p), and
    K z_top**p = exp(ln_segment_full), so z = z_top (1 - Q/exp(ln_segment_full))**(1/p).
    """
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        frac = np.exp(ln_drawn - ln_segment_full)
        return z_top * np.exp(np.log1p(-np.minimum(frac, 1.0)) / p_exp)


def drawn_funnel(x0, z0, drawn, params: TwoZoneParams) -> tuple[np.ndarray, np.ndarray]:
    """Position (x, z) [L] after drawing ``drawn`` [L**2] of the particle that started at (x0, z0).

    Applied to a level of particles this is the drawn funnel of Section 3.4. A particle
    whose discharged quantity Q0 <= drawn has left through the drawpoint: (NaN, NaN).
    """
    p = params
    x0, z0, drawn = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (x0, z0, drawn)))
    with np.errstate(divide="ignore"):
        ln_q = np.log(drawn)
    c = level_coefficients(z0, p)
    s0 = x0 - c.u
    s0sq = np.square(s0)
    ln_q_l = c.a1 + c.k1 * s0sq  # zone A part (all of Q0 in zone A)
    ln_q_b = c.a2 + c.k2 * s0sq  # zone B part (-inf in zone A)
    ln_q0 = np.logaddexp(ln_q_l, ln_q_b)
    p_a, p_b = 0.5 * p.alpha + 1.0, 0.5 * p.alpha1 + 1.0
    ln_z0 = np.log(z0)

    # Still in zone B: Q < Q_B; Q_B's closed form from 0 is f sqrt(pi beta1) 2/(a1+2) z0**p_b e^(..)
    ln_b_full = np.log(p.f) + log_prefactor(p.alpha1, p.beta1) + p_b * ln_z0 + c.k2 * s0sq
    z_b = _level_after(z0, p_b, ln_q, ln_b_full)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_b = (z_b - p.z_l) * p.cot_dip + s0 * (z_b / z0) ** (0.5 * p.alpha1)

    # In zone A: the rest of the draw acts on the segment below z_top (z0 or z_l).
    in_b = c.in_zone_b
    with np.errstate(divide="ignore", invalid="ignore"):
        ln_rest = np.where(in_b, ln_q + np.log1p(-np.exp(np.minimum(ln_q_b - ln_q, 0.0))), ln_q)
    z_top = np.minimum(z0, p.z_l)
    x_top = np.where(in_b, trace_x(x0, z0, z_top, p), x0)
    z_a = _level_after(z_top, p_a, ln_rest, ln_q_l)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_a = x_top * (z_a / z_top) ** (0.5 * p.alpha)

    still_in_b = in_b & (ln_q < ln_q_b)
    x = np.where(still_in_b, x_b, x_a)
    z = np.where(still_in_b, z_b, z_a)
    gone = ln_q >= ln_q0
    return np.where(gone, np.nan, x), np.where(gone, np.nan, z)
