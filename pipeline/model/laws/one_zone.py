"""Ren's stochastic medium with a vertical flow axis everywhere: zone A without z_L.

    ln Q0 = ln(2/(alpha+2) sqrt(pi beta)) + (alpha/2 + 1) ln z0 + x0**2 / (beta z0**alpha)

Q0 is the drawn amount dz / P integrated along the particle's trace, P the Gaussian
transition density of width sqrt(beta z**alpha / 2) (``pipeline.model.theory`` zone A, computed
with the same operations, so both agree to the last bit). Units: alpha [-], beta
[L**(2-alpha)], Q0 [L**2].
"""

from __future__ import annotations

import numpy as np

from pipeline.model.laws.base import FlowLaw, Parameter, vertical_outline
from pipeline.model.theory.discharge import log_prefactor

ALPHA = Parameter("alpha", "1", "log", 1e-3, 20.0)
BETA = Parameter("beta", "L**(2-alpha)", "log", 1e-6, 1e6)


def coefficients(z, alpha: float, beta: float):
    """(a, k) of ln Q0 = a + k x**2 at levels z > 0 [L] (NaN at z <= 0)."""
    z = np.asarray(z, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ln_z = np.log(np.where(z > 0.0, z, np.nan))
        a = log_prefactor(alpha, beta) + (0.5 * alpha + 1.0) * ln_z
        k = np.exp(-alpha * ln_z) / beta
    return a, k


def log_discharge(x, z, alpha: float, beta: float) -> np.ndarray:
    x, z = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(z, dtype=float))
    a, k = coefficients(z, alpha, beta)
    return a + k * np.square(x)


def gradient(x, z, alpha: float, beta: float) -> tuple[np.ndarray, np.ndarray]:
    """(ln Q0, columns d/d alpha, d/d beta) at flattened points."""
    x, z = (np.ravel(v).astype(float) for v in np.broadcast_arrays(x, z))
    a, k = coefficients(z, alpha, beta)
    e = k * np.square(x)  # x**2 / (beta z**alpha)
    ln_z = np.log(z)
    grad = np.empty((x.size, 2))
    grad[:, 0] = -1.0 / (alpha + 2.0) + 0.5 * ln_z - e * ln_z
    grad[:, 1] = (0.5 - e) / beta
    return a + e, grad


def outline(height, z, alpha: float, beta: float):
    h, z = np.broadcast_arrays(np.asarray(height, dtype=float), np.asarray(z, dtype=float))
    a_h, _ = coefficients(h, alpha, beta)
    a, k = coefficients(z, alpha, beta)
    return vertical_outline(a_h, a, k, z, h)


class OneZone(FlowLaw):
    name = "one_zone"
    parameters = (ALPHA, BETA)

    def log_discharge(self, x, z, theta):
        return log_discharge(x, z, *theta)

    def log_discharge_gradient(self, x, z, theta):
        return gradient(x, z, *theta)

    def outline(self, height, z, theta):
        return outline(height, z, *theta)

    def starts(self):
        return [np.array([a, b]) for a in (1.0, 1.5, 0.6) for b in (1.0,)]
