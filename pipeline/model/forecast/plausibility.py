"""Whether a forecast's geometry makes sense for the fit behind it (pure: numpy only).

A forecast can run to the end and still say nothing: the ore lies beyond anything the
drawn quantities reach, its numbers were written in another unit than the file states, or
waste lies between the drawpoint and the ore so that the stop point fires at the first
draw. Each check gives one line, or None; ``geometry_warnings`` gives them all
(docs/forecast.md, "Warnings"). Lengths in the fit's unit L, areas in L**2.

- out of reach: the recovery stays below ``REACH_MIN`` over the whole curve (up to the
  IEZ's top at 1.5 times the ore's top);
- implausible area: the ore's area is more than ``AREA_HIGH`` times, or less than
  ``AREA_LOW`` of, the scheme's model section (the box its markers span: x_min..x_max,
  0..z_max). A length_unit under which the numbers would make a plausible ore near the
  model is named as the likely slip;
- first stop: the stop point is the curve's first point (recovery there about 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.model.forecast.curve import Forecast
from pipeline.model.forecast.geometry import LENGTH_UNITS_M, polygon_area

REACH_MIN = 0.01  # recovery below this on the whole curve: the ore is out of reach
AREA_HIGH = 10.0  # ore area over the model section above this: far beyond what the fit saw
AREA_LOW = 1e-3  # below this: smaller than the markers' spacing can resolve
NEAR = 3.0  # a unit reading is likely when it puts the ore within NEAR x the model's extent


@dataclass(frozen=True)
class ModelExtent:
    """The scheme's lab model as its markers span it [L]: x from ``x_min`` to ``x_max``, z up to ``z_max``."""

    x_min: float
    x_max: float
    z_max: float

    @property
    def area(self) -> float:
        """The model section [L**2]: the markers' box down to the drawpoint level."""
        return (self.x_max - self.x_min) * self.z_max

    @property
    def extent(self) -> float:
        """The farthest the box reaches from the drawpoint along x or z [L]."""
        return max(abs(self.x_min), abs(self.x_max), self.z_max)


def nearest_distance(vertices: np.ndarray) -> float:
    """The distance from the drawpoint (0, 0) to the polygon [L]; 0 when an edge passes through it.

    The ore lies in z >= 0, so the drawpoint is never strictly inside: the nearest point is on an edge.
    """
    a = np.asarray(vertices, float)
    d = np.roll(a, -1, axis=0) - a
    t = np.clip(-(a * d).sum(axis=1) / np.maximum((d * d).sum(axis=1), 1e-300), 0.0, 1.0)
    return float(np.min(np.hypot(*(a + t[:, None] * d).T)))


def likely_unit(vertices: np.ndarray, declared: str, extent: ModelExtent) -> str | None:
    """The length unit in which the file's numbers make a plausible ore near the model, or None.

    ``vertices`` are the file's numbers converted from ``declared`` to the fit's unit; read in
    unit u they would be s = m(u) / m(declared) times as long. A unit qualifies when its
    reading gives an area within AREA_LOW..AREA_HIGH of the model section and every vertex
    within NEAR x the model's extent of the drawpoint; the one whose area is nearest the
    model's (in log) wins.
    """
    area = abs(polygon_area(np.asarray(vertices, float)))
    best, best_score = None, math.inf
    for unit, metres in LENGTH_UNITS_M.items():
        if unit == declared:
            continue
        s = metres / LENGTH_UNITS_M[declared]
        ratio = area * s * s / extent.area
        far = float(np.max(np.hypot(*np.asarray(vertices, float).T))) * s
        if AREA_LOW <= ratio <= AREA_HIGH and far <= NEAR * extent.extent and abs(math.log(ratio)) < best_score:
            best, best_score = unit, abs(math.log(ratio))
    return best


def _slip(vertices, declared, extent) -> str:
    unit = None if extent is None else likely_unit(vertices, declared, extent)
    if unit is not None:
        return f"length_unit '{declared}' where '{unit}' was meant?"
    return "check the ore's coordinates (the drawpoint at (0, 0)) and its length_unit"


def out_of_reach(fc: Forecast, vertices: np.ndarray, unit: str) -> str | None:
    """A warning when the recovery stays below REACH_MIN over the whole curve."""
    best = float(np.max(fc.recovery))
    if best >= REACH_MIN:
        return None
    return (f"the ore lies outside the reach of the drawn quantities: recovery at most {best:.3f} up to "
            f"Q = {fc.drawn[-1]:.4g} {unit}2, the ore {nearest_distance(vertices):.4g} {unit} from the drawpoint "
            "at its nearest")


def implausible_area(ore_area: float, extent: ModelExtent, unit: str) -> str | None:
    """A warning when the ore's area is out of AREA_LOW..AREA_HIGH of the model section."""
    ratio = ore_area / extent.area
    if AREA_LOW <= ratio <= AREA_HIGH:
        return None
    times = f"{ratio:.3g} times" if ratio > 1 else f"1/{1 / ratio:.3g} of"
    return (f"ore area {ore_area:.4g} {unit}2 is {times} the scheme's model section "
            f"({extent.x_max - extent.x_min:.3g} x {extent.z_max:.3g} {unit}, the box of its markers)")


def stop_at_first_point(fc: Forecast, unit: str) -> str | None:
    """A warning when the stop point is the curve's first point: it says nothing of the ore."""
    if not (math.isfinite(fc.stop_drawn) and fc.stop_drawn <= fc.drawn[0]):
        return None
    why = ("waste touches the drawpoint (the ore's base does not cover it), so waste arrives first"
           if fc.dilution_entry.drawn == 0.0 else f"the cutoff {fc.cutoff:g} is reached at the first draw")
    return (f"the stop point is the first point of the curve (Q = {fc.stop_drawn:.4g} {unit}2, recovery "
            f"{fc.recovery_at_stop:.3f}): {why}; read the recovery curve instead, or give an ore whose base "
            "covers the drawpoint")


def geometry_warnings(fc: Forecast, vertices: np.ndarray, unit: str, declared: str,
                      extent: ModelExtent | None) -> list[str]:
    """Every warning of a forecast on ``vertices`` [fit unit ``unit``], written in ``declared``.

    ``extent``: the scheme's model (None: unknown, no area check). A unit slip is named on
    the area warning, or on the reach warning when the area is plausible.
    """
    found = []
    area = None if extent is None else implausible_area(fc.ore_area, extent, unit)
    reach = out_of_reach(fc, vertices, unit)
    if area is not None:
        found.append(f"{area}: {_slip(vertices, declared, extent)}")
    if reach is not None:
        found.append(reach + ("" if area is not None else f": {_slip(vertices, declared, extent)}"))
    elif (first := stop_at_first_point(fc, unit)) is not None:  # out of reach: the stop is waste alone
        found.append(first)
    return found
