"""Derivatives of ln Q0 with respect to the flow parameters, in closed form.

Used by the fits (gradients of likelihoods, Jacobians for standard errors). With
``mu = ln Q0`` (``discharge``), zone A::

    mu = ln(2/(alpha+2)) + ln sqrt(pi beta) + (alpha/2 + 1) ln z + x**2 / (beta z**alpha)

and zone B ``mu = logaddexp(L, B)`` with L the zone A form at (x_L, z_l),
``x_L**2 = s0**2 (z_l/z)**alpha1``, and
``B = ln f + ln(2/(alpha1+2)) + ln sqrt(pi beta1) + ln(z**p1 - z_l**p1) + s0**2/(beta1 z**alpha1)``,
``p1 = alpha1/2 + 1``. z_l and the dip are held fixed (they are not fitted by gradient).
Units: d mu / d beta in 1/[beta], and so on; columns in PARAMETER_ORDER.
"""

from __future__ import annotations

import numpy as np

from pipeline.model.theory.discharge import level_coefficients
from pipeline.model.theory.params import TwoZoneParams

PARAMETER_ORDER = ("alpha", "beta", "alpha1", "beta1", "f")


def log_discharge_gradient(x, z, params: TwoZoneParams) -> tuple[np.ndarray, np.ndarray]:
    """(ln Q0, d ln Q0 / d theta) at points (x, z) > 0 [L]; the gradient has shape (n, 5).

    ``x`` and ``z`` are flattened to 1-D; columns follow ``PARAMETER_ORDER``.
    """
    p = params
    x, z = (np.ravel(v).astype(float) for v in np.broadcast_arrays(x, z))
    c = level_coefficients(z, p)
    s2 = np.square(x - c.u)
    t1 = c.a1 + c.k1 * s2  # ln Q_L (all of ln Q0 in zone A)
    t2 = c.a2 + c.k2 * s2  # ln Q_B (-inf in zone A)
    mu = np.logaddexp(t1, t2)
    w1 = np.exp(t1 - mu)
    w2 = np.exp(t2 - mu)  # 0 in zone A
    in_b = c.in_zone_b
    ln_z = np.log(z)
    ln_zl = np.log(p.z_l)
    ln_z_a = np.where(in_b, ln_zl, ln_z)  # the level where the zone A form is evaluated
    e1 = c.k1 * s2  # x_A**2 / (beta z_A**alpha), the zone A exponent
    grad = np.zeros((x.size, 5))
    grad[:, 0] = w1 * (-1.0 / (p.alpha + 2.0) + 0.5 * ln_z_a - e1 * ln_z_a)
    grad[:, 1] = w1 * (0.5 - e1) / p.beta
    if in_b.any():
        b = in_b
        e2 = c.k2[b] * s2[b]  # s0**2 / (beta1 z**alpha1)
        ln_r = ln_zl - ln_z[b]  # ln(z_l / z) < 0
        p1 = 0.5 * p.alpha1 + 1.0
        r_p1 = np.exp(p1 * ln_r)
        # d ln(z**p1 - z_l**p1)/d alpha1 = (ln z - r**p1 ln z_l) / (2 (1 - r**p1))
        d_span = 0.5 * (ln_z[b] - r_p1 * ln_zl) / (-np.expm1(p1 * ln_r))
        d_b_alpha1 = -1.0 / (p.alpha1 + 2.0) + d_span - e2 * ln_z[b]
        d_l_alpha1 = e1[b] * ln_r  # x_L**2 = s0**2 (z_l/z)**alpha1
        grad[b, 2] = w1[b] * d_l_alpha1 + w2[b] * d_b_alpha1
        grad[b, 3] = w2[b] * (0.5 - e2) / p.beta1
        grad[b, 4] = w2[b] / p.f
    return mu, grad
