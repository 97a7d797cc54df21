"""The Janelid-Kvapil draw ellipsoid in 2D: an ellipse with its lower tip at the drawpoint.

The ellipse of height h (major axis, vertical) and eccentricity eps has semi-axes h/2 and
(h/2) sqrt(1 - eps**2). A point (x0, z0) lies on the one of height

    h = z0 + x0**2 / ((1 - eps**2) z0)

and is drawn when that ellipse's area has been drawn: Q0 = (pi/4) sqrt(1 - eps**2) h**2.
eps [-] is fitted through logit(eps). Units: lengths in L, Q0 in L**2.
"""

from __future__ import annotations

import numpy as np

from pipeline.model.laws.base import FlowLaw, Parameter

EPSILON = Parameter("epsilon", "1", "logit", 1e-6, 1.0 - 1e-9)
_LN_PI_4 = float(np.log(np.pi / 4.0))


def _height(x, z, q):
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(z > 0.0, z + np.square(x) / (q * z), np.nan)


def log_discharge(x, z, epsilon: float) -> np.ndarray:
    x, z = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(z, dtype=float))
    q = 1.0 - epsilon * epsilon  # (minor / major axis)**2
    with np.errstate(divide="ignore"):
        return _LN_PI_4 + 0.5 * np.log(q) + 2.0 * np.log(_height(x, z, q))


def gradient(x, z, epsilon: float) -> tuple[np.ndarray, np.ndarray]:
    """(ln Q0, column d/d eps) at flattened points."""
    x, z = (np.ravel(v).astype(float) for v in np.broadcast_arrays(x, z))
    q = 1.0 - epsilon * epsilon
    h = _height(x, z, q)
    mu = _LN_PI_4 + 0.5 * np.log(q) + 2.0 * np.log(h)
    # d mu / d q = 1/(2q) - 2 x**2 / (q**2 z h); dq/d eps = -2 eps
    d_q = 0.5 / q - 2.0 * np.square(x) / (q * q * z * h)
    return mu, (-2.0 * epsilon * d_q)[:, None]


def outline(height, z, epsilon: float):
    """x**2 = (H - z) (1 - eps**2) z: the ellipse of height H itself."""
    h, z = np.broadcast_arrays(np.asarray(height, dtype=float), np.asarray(z, dtype=float))
    q = 1.0 - epsilon * epsilon
    inside = (z > 0.0) & (z <= h)
    with np.errstate(invalid="ignore"):
        half = np.sqrt(np.where(inside, (h - z) * q * z, np.nan))
    return -half, half


class Ellipse(FlowLaw):
    name = "ellipse"
    parameters = (EPSILON,)

    def log_discharge(self, x, z, theta):
        return log_discharge(x, z, theta[0])

    def log_discharge_gradient(self, x, z, theta):
        return gradient(x, z, theta[0])

    def outline(self, height, z, theta):
        return outline(height, z, theta[0])

    def starts(self):
        return [np.array([0.9]), np.array([0.5]), np.array([0.98])]
