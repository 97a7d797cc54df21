"""Marker observations as the fits see them: positions and censored ln discharge.

Lengths are in the fit's length unit U (``LENGTH_UNITS_M``), discharges in U**2 (area per
unit model thickness). A drawn marker's discharge lies in (lo, hi]; an undrawn one's
exceeds lo = all that was drawn (hi = +inf); a marker drawn in step 1 has lo = 0.

The contamination terms of the ``robust`` fit also need each marker's recorded step and
its test's draw schedule (``ln_cum``: ln of the cumulative discharge after each step, one
array per test index). When they are not given they are rebuilt from the intervals: the
steps that hold a marker, numbered in order (exact when every step drew a marker).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.core.units import LENGTH_UNITS_M
from pipeline.model.levels import LEVEL_TOLERANCE, marker_levels  # noqa: F401 (part of this module's names)


def _schedule_from_intervals(ln_lo, ln_hi, test_index) -> tuple[np.ndarray, ...]:
    n = int(test_index.max()) + 1 if test_index.size else 0
    out = []
    for t in range(n):
        sel = test_index == t
        ends = np.concatenate([ln_hi[sel], ln_lo[sel]])
        out.append(np.unique(ends[np.isfinite(ends)]))
    return tuple(out)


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
    step: np.ndarray | None = None  # recorded draw step (1..K), 0 for undrawn
    ln_cum: tuple | None = field(default=None, repr=False)  # per test: ln cumulative discharge [ln U**2]
    marker_id: np.ndarray | None = None  # labels, for reports of suspect markers

    def __post_init__(self):
        if self.ln_cum is None:
            object.__setattr__(self, "ln_cum", _schedule_from_intervals(self.ln_lo, self.ln_hi, self.test_index))
        if self.step is None:
            step = np.zeros(self.x.size, int)
            for t, cum in enumerate(self.ln_cum):
                sel = (self.test_index == t) & np.isfinite(self.ln_hi)
                step[sel] = np.searchsorted(cum, self.ln_hi[sel] - 1e-12) + 1
            object.__setattr__(self, "step", step)
        if self.marker_id is None:
            object.__setattr__(self, "marker_id", np.array([f"#{i + 1}" for i in range(self.x.size)], object))

    @classmethod
    def from_si(cls, x_m, z_m, q_lo_m2, q_hi_m2, test_index, dip_deg: float, unit: str = "dm", *,
                step=None, cum_m2=None, marker_id=None):
        """From metres and m**2 (q_hi None/NaN for undrawn markers, q_lo 0 for step 1).

        ``cum_m2``: per test index, the cumulative discharge after each step [m**2].
        """
        if unit not in LENGTH_UNITS_M:
            raise ValueError(f"unknown length unit {unit!r}; known: {', '.join(LENGTH_UNITS_M)}")
        per_m = 1.0 / LENGTH_UNITS_M[unit]
        q_lo = np.asarray(q_lo_m2, float) * per_m**2
        q_hi = np.asarray(np.where(np.equal(q_hi_m2, None), np.nan, q_hi_m2), float) * per_m**2
        with np.errstate(divide="ignore"):
            ln_lo = np.log(q_lo)
        ln_hi = np.where(np.isfinite(q_hi), np.log(np.where(q_hi > 0, q_hi, np.nan)), np.inf)
        ln_cum = None
        if cum_m2 is not None:
            ln_cum = tuple(np.log(np.asarray(c, float) * per_m**2) for c in cum_m2)
        return cls(np.asarray(x_m, float) * per_m, np.asarray(z_m, float) * per_m, ln_lo, ln_hi,
                   np.asarray(test_index, int), float(dip_deg), unit,
                   None if step is None else np.asarray(step, int), ln_cum,
                   None if marker_id is None else np.asarray(marker_id, object))

    @property
    def drawn(self) -> np.ndarray:
        return np.isfinite(self.ln_hi)

    @property
    def n_tests(self) -> int:
        return int(np.unique(self.test_index).size) if self.test_index.size else 0

    def n_steps(self) -> np.ndarray:
        """Each marker's test's number of draw steps K (at least 1)."""
        k = np.array([max(c.size, 1) for c in self.ln_cum], float)
        return k[self.test_index] if self.test_index.size else np.zeros(0)

    def ln_total(self) -> np.ndarray:
        """ln of all that the marker's test drew [ln U**2] (undrawn markers: their lower bound)."""
        last = np.array([c[-1] if c.size else -np.inf for c in self.ln_cum])
        total = last[self.test_index] if self.test_index.size else np.zeros(0)
        # never below what the marker's own record says was drawn
        with np.errstate(invalid="ignore"):
            return np.where(self.drawn, np.fmax(total, self.ln_hi), self.ln_lo)

    def ln_midpoint(self) -> np.ndarray:
        """ln of the mass interval's midpoint (drawn markers; NaN for undrawn): the paper's datum."""
        lo = np.exp(self.ln_lo)
        with np.errstate(invalid="ignore"):
            return np.where(self.drawn, np.log(0.5 * (lo + np.exp(self.ln_hi))), np.nan)

    def subset(self, mask) -> "MarkerObservations":
        m = np.asarray(mask, bool)
        return MarkerObservations(self.x[m], self.z[m], self.ln_lo[m], self.ln_hi[m],
                                  self.test_index[m], self.dip_deg, self.unit,
                                  self.step[m], self.ln_cum, self.marker_id[m])

    def levels(self) -> np.ndarray:
        """The marker levels [U], ascending (``marker_levels``)."""
        return marker_levels(self.z)[0]

    def level_index(self) -> np.ndarray:
        """Each marker's level, as an index into ``levels()``."""
        return marker_levels(self.z)[1]
