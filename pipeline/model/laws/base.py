"""What every flow law offers: ln Q0, its gradient in theta, the IEZ outline, parameters.

A law is an immutable object; its parameter vector ``theta`` is a 1-D array in the order
of ``parameters``. Fits move in unbounded coordinates u: ``log`` parameters are exp(u),
``logit`` parameters expit(u) (a pure number in (0, 1)). Units: lengths in the law's
length unit L, Q0 in L**2 (per unit model thickness); each parameter names its unit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import expit, logit


@dataclass(frozen=True)
class Parameter:
    """One flow parameter: name, unit (in the length unit L), transform, plausible range."""

    name: str
    unit: str
    transform: str  # "log" (theta > 0) or "logit" (0 < theta < 1)
    low: float
    high: float


class FlowLaw:
    """Base of the laws: subclasses set ``name``, ``parameters`` and the three methods."""

    name: str = ""
    parameters: tuple[Parameter, ...] = ()

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    def log_discharge(self, x, z, theta) -> np.ndarray:
        """ln Q0 [ln L**2] of particles starting at (x, z) [L], broadcast."""
        raise NotImplementedError

    def log_discharge_gradient(self, x, z, theta) -> tuple[np.ndarray, np.ndarray]:
        """(ln Q0, d ln Q0 / d theta) at flattened points (x, z) > 0; gradient (n, k)."""
        raise NotImplementedError

    def outline(self, height, z, theta) -> tuple[np.ndarray, np.ndarray]:
        """Left and right IEZ boundary x [L] at levels z for draw height ``height`` [L];
        NaN above the height or at z <= 0. On it ln Q0 equals the apex's ln Q_F."""
        raise NotImplementedError

    def apex(self, height) -> tuple[np.ndarray, np.ndarray]:
        """(x, z) of the IEZ apex for draw heights ``height`` [L]: on the vertical axis."""
        h = np.asarray(height, dtype=float)
        return np.zeros_like(h), h

    def starts(self) -> list[np.ndarray]:
        """Starting points of a fit (theta), tried in turn."""
        raise NotImplementedError

    # unbounded coordinates of the fits
    def to_free(self, theta) -> np.ndarray:
        theta = np.asarray(theta, float)
        return np.array([np.log(t) if p.transform == "log" else logit(t) for p, t in zip(self.parameters, theta)])

    def from_free(self, u) -> np.ndarray:
        u = np.asarray(u, float)
        return np.array([np.exp(v) if p.transform == "log" else expit(v) for p, v in zip(self.parameters, u)])

    def dtheta_du(self, theta) -> np.ndarray:
        theta = np.asarray(theta, float)
        return np.array([t if p.transform == "log" else t * (1.0 - t) for p, t in zip(self.parameters, theta)])

    def free_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The plausible range in the free coordinates (a fit ending at its edge is ``boundary``)."""
        lo = self.to_free([p.low for p in self.parameters])
        hi = self.to_free([p.high for p in self.parameters])
        return lo, hi


def vertical_outline(ln_target, a, k, z, height):
    """Outline of a law with ln Q0 = a(z) + k(z) w, w = x**2 (one term, vertical axis).

    Returns (left, right); NaN where the level lies outside (0, height].
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        w = (ln_target - a) / k
        w = np.where(np.isclose(w, 0.0, atol=1e-12 * (np.abs(ln_target) + 1.0) / np.where(k > 0, k, 1.0)) & (w < 0),
                     0.0, w)
        half = np.sqrt(np.where(w >= 0.0, w, np.nan))
    inside = (z > 0.0) & (z <= height)
    return np.where(inside, -half, np.nan), np.where(inside, half, np.nan)
