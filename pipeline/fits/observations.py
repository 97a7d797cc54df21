"""Marker observations as the fits see them: positions and censored ln discharge.

Lengths are in the fit's length unit U (``LENGTH_UNITS_M``), discharges in U**2 (area per
unit model thickness). A drawn marker's discharge lies in (lo, hi]; an undrawn one's
exceeds lo = all that was drawn (hi = +inf); a marker drawn in step 1 has lo = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LENGTH_UNITS_M = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0}


@dataclass(frozen=True)
class MarkerObservations:
    """Markers of one or more tests of one scheme, in length unit ``unit``."""

    x: np.ndarray  # [U]
    z: np.ndarray  # [U]
    ln_lo: np.ndarray  # ln of the lower bound [ln U**2]; -inf for step 1
    ln_hi: np.ndarray  # ln of the upper bound [ln U**2]; +inf for undrawn markers
    test_index: np.ndarray  # which test each marker belongs to (0, 1, ...)
    dip_deg: float
    unit: str = "dm"

    @classmethod
    def from_si(cls, x_m, z_m, q_lo_m2, q_hi_m2, test_index, dip_deg: float, unit: str = "dm"):
        """From metres and m**2 (q_hi None/NaN for undrawn markers, q_lo 0 for step 1)."""
        if unit not in LENGTH_UNITS_M:
            raise ValueError(f"unknown length unit {unit!r}; known: {', '.join(LENGTH_UNITS_M)}")
        per_m = 1.0 / LENGTH_UNITS_M[unit]
        q_lo = np.asarray(q_lo_m2, float) * per_m**2
        q_hi = np.asarray(np.where(np.equal(q_hi_m2, None), np.nan, q_hi_m2), float) * per_m**2
        with np.errstate(divide="ignore"):
            ln_lo = np.log(q_lo)
        ln_hi = np.where(np.isfinite(q_hi), np.log(np.where(q_hi > 0, q_hi, np.nan)), np.inf)
        return cls(np.asarray(x_m, float) * per_m, np.asarray(z_m, float) * per_m, ln_lo, ln_hi,
                   np.asarray(test_index, int), float(dip_deg), unit)

    @property
    def drawn(self) -> np.ndarray:
        return np.isfinite(self.ln_hi)

    @property
    def n_tests(self) -> int:
        return int(np.unique(self.test_index).size) if self.test_index.size else 0

    def ln_midpoint(self) -> np.ndarray:
        """ln of the mass interval's midpoint (drawn markers; NaN for undrawn): the paper's datum."""
        lo = np.exp(self.ln_lo)
        with np.errstate(invalid="ignore"):
            return np.where(self.drawn, np.log(0.5 * (lo + np.exp(self.ln_hi))), np.nan)

    def subset(self, mask) -> "MarkerObservations":
        m = np.asarray(mask, bool)
        return MarkerObservations(self.x[m], self.z[m], self.ln_lo[m], self.ln_hi[m],
                                  self.test_index[m], self.dip_deg, self.unit)

    def levels(self) -> np.ndarray:
        """The distinct marker levels [U], ascending."""
        return np.unique(np.round(self.z, 9))
