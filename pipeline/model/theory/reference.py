"""Numerical reference for Q0: the paper's route (trace ODE and quadrature of dz / P).

Kept for tests and benchmarks; production code uses the closed forms of ``discharge``.
The trace dx/dz = v_x / v_z (``field.trace_slope``) and the drawn amount
dQ = dz / P (Eq. 8) are integrated together with ``scipy.integrate.solve_ivp`` in
t = ln z, one zone at a time, from the particle's level down to the drawpoint. Each
segment's quadrature is scaled by P where the segment starts (g = ln(1/P) there), so nothing overflows; the segments are added in log space. The part below
z_min = z_top * exp(-ln_z_span) is left out (a share below exp(-ln_z_span)).
Units: lengths in L, ln Q0 in ln L**2.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from pipeline.model.theory.field import log_density, trace_slope
from pipeline.model.theory.params import TwoZoneParams


def _segment(x_top: float, z_top: float, z_bottom: float, params: TwoZoneParams, rtol: float):
    """Integrate from z_top down to z_bottom; returns (x at z_bottom, ln of the drawn amount)."""
    g0 = -float(log_density(x_top, z_top, params))  # ln(1/P) at the top: scale of the integrand
    # exp(ln z_l) may round to the other side of z_l: keep every stage in this segment's zone
    in_b = z_bottom >= params.z_l
    z_lo, z_hi = (np.nextafter(params.z_l, np.inf), np.inf) if in_b else (0.0, params.z_l)

    def rhs(t, y):
        z = min(max(np.exp(t), z_lo), z_hi)
        x = y[0]
        # d/dt = z d/dz; dQ/dt = -(z / P) along decreasing t, scaled by exp(-g0)
        return [z * float(trace_slope(x, z, params)), -z * np.exp(-float(log_density(x, z, params)) - g0)]

    # the scaled integrand is z_top at the start, so J is of order z_top
    scale = max(abs(x_top), z_top)
    sol = solve_ivp(
        rhs,
        (np.log(z_top), np.log(z_bottom)),
        [x_top, 0.0],
        method="DOP853",
        rtol=rtol,
        atol=[rtol * scale * 1e-3, rtol * z_top * 1e-3],
    )
    if not sol.success:  # pragma: no cover - solve_ivp reports, we surface it
        raise RuntimeError(f"reference integration failed: {sol.message}")
    x_end, j_end = sol.y[0, -1], sol.y[1, -1]
    return float(x_end), g0 + float(np.log(j_end))


def log_discharge_reference(x0: float, z0: float, params: TwoZoneParams, rtol: float = 1e-12,
                            ln_z_span: float = 40.0) -> float:
    """ln Q0 of one particle at (x0, z0) [L] by numerical integration (scalar, slow)."""
    if z0 <= 0.0:
        raise ValueError(f"z0 must be > 0, got {z0!r}")
    parts = []
    x_top, z_top = float(x0), float(z0)
    if z0 > params.z_l:
        # stop the zone B segment exactly at z_l: the density changes form there
        x_top, ln_q_b = _segment(x_top, z_top, params.z_l, params, rtol)
        parts.append(ln_q_b)
        z_top = params.z_l
    _, ln_q_a = _segment(x_top, z_top, z_top * np.exp(-ln_z_span), params, rtol)
    parts.append(ln_q_a)
    return float(np.logaddexp.reduce(parts))
