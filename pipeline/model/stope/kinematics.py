"""The drawn funnel as a map of the plane: gradients and its deformation gradient, in closed form.

In one drawpoint's frame (x across, z up, lengths in L) every particle is labelled by two
numbers the draw treats simply: its trace, ``psi``, and its discharged quantity ``Q0``.
Along a trace ``psi`` is constant (``x z**(-alpha/2)`` in zone A; in zone B
``s z**(-alpha1/2) z_l**((alpha1-alpha)/2)``, ``s = x - u(z)``, which is the zone A label of
the point where the trace crosses ``z_l``), and drawing Q moves the particle along its trace
to the point whose ``Q0`` is the old one minus Q (``pipeline.model.theory.traces.drawn_funnel``).
In the coordinates (psi, Q0) the draw is a translation, so its deformation gradient is

    F = L(new)**-1 diag(1, Q0_old / Q0_new) L(old),   L = [grad psi; grad ln Q0]

with everything in closed form. ``det F`` is 1 inside one zone (the velocity field is
divergence free there, Eq. 4) and P_A / P_B at the crossing of ``z_l``: the law's flux
through a zone B level is 1/f of the draw (docs/forecast.md, mass balance), so material
that comes down through ``z_l`` takes up more room below it.

Units: x, z in L; grad ln Q0 in 1/L; grad psi in L**(-alpha/2); F is dimensionless.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pipeline.model.theory.discharge import level_coefficients
from pipeline.model.theory.params import TwoZoneParams


class Gradients(NamedTuple):
    """ln Q0 [ln L**2] and the gradients of ln Q0 [1/L] and of the trace label psi at points."""

    log_q0: np.ndarray
    q_x: np.ndarray
    q_z: np.ndarray
    psi_x: np.ndarray
    psi_z: np.ndarray


def gradients(x, z, params: TwoZoneParams) -> Gradients:
    """ln Q0 and the gradients of ln Q0 and psi at (x, z), z > 0 [L] (1-D arrays)."""
    p = params
    x = np.asarray(x, float)
    z = np.asarray(z, float)
    c = level_coefficients(z, p)
    s = x - c.u
    s2 = s * s
    in_b = c.in_zone_b
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        t1 = c.a1 + c.k1 * s2
        t2 = c.a2 + c.k2 * s2
        lq = np.logaddexp(t1, t2)
        w1 = np.exp(t1 - lq)
        w2 = np.where(in_b, np.exp(t2 - lq), 0.0)
        pa, pb = 0.5 * p.alpha + 1.0, 0.5 * p.alpha1 + 1.0
        cot = p.cot_dip
        # zone A: ln Q0 = a1 + k1 x**2, a1' = pa / z, k1' = -alpha k1 / z
        qx_a = 2.0 * c.k1 * x
        qz_a = pa / z - p.alpha * c.k1 * s2 / z
        # zone B: d/dz at fixed x, ds/dz = -cot; k' = -alpha1 k / z; a2' = pb / (z (1 - (z_l/z)**pb))
        a2p = pb / (z * -np.expm1(pb * np.log(p.z_l / z)))
        qx_b = 2.0 * s * (w1 * c.k1 + w2 * c.k2)
        qz_b = (w1 * (-p.alpha1 * c.k1 * s2 / z - 2.0 * s * cot * c.k1)
                + w2 * (a2p - p.alpha1 * c.k2 * s2 / z - 2.0 * s * cot * c.k2))
        # psi
        za = z ** (-0.5 * p.alpha)
        px_a, pz_a = za, -0.5 * p.alpha * x * za / z
        k = p.z_l ** (0.5 * (p.alpha1 - p.alpha))
        zb = k * z ** (-0.5 * p.alpha1)
        px_b, pz_b = zb, zb * (-cot - 0.5 * p.alpha1 * s / z)
    return Gradients(lq, np.where(in_b, qx_b, qx_a), np.where(in_b, qz_b, qz_a),
                     np.where(in_b, px_b, px_a), np.where(in_b, pz_b, pz_a))


def deformation(old: Gradients, new: Gradients, log_drawn: float) -> tuple[np.ndarray, ...]:
    """F = d(new position) / d(old position) of the draw of exp(``log_drawn``): (F11, F12, F21, F22).

    ``old`` at the particles' positions before the draw, ``new`` after it (both in the
    drawpoint's frame). Rows of L are (psi_x, psi_z) and (q_x, q_z); the ratio Q0_old / Q0_new
    is 1 / (1 - Q / Q0_old), formed without Q0 itself.
    """
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        ratio = 1.0 / -np.expm1(log_drawn - old.log_q0)
        # M = diag(1, ratio) L_old
        m11, m12 = old.psi_x, old.psi_z
        m21, m22 = ratio * old.q_x, ratio * old.q_z
        det = new.psi_x * new.q_z - new.psi_z * new.q_x
        i11, i12 = new.q_z / det, -new.psi_z / det
        i21, i22 = -new.q_x / det, new.psi_x / det
    return (i11 * m11 + i12 * m21, i11 * m12 + i12 * m22, i21 * m11 + i22 * m21, i21 * m12 + i22 * m22)


def area_ratio(old: Gradients, new: Gradients, log_drawn: float) -> np.ndarray:
    """det F, formed as (Q0_old / Q0_new) det L(old) / det L(new): no cancellation of F's entries.

    Next to the drawpoint F's entries grow without bound while det F stays 1 (zone A); the
    product form keeps it exact where the determinant of F's entries would not.
    """
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        ratio = 1.0 / -np.expm1(log_drawn - old.log_q0)
        d_old = old.psi_x * old.q_z - old.psi_z * old.q_x
        d_new = new.psi_x * new.q_z - new.psi_z * new.q_x
        return np.abs(ratio * d_old / d_new)
