"""Competing flow laws behind one interface (``base.FlowLaw``), pure numpy/scipy.

``two_zone`` (``pipeline.model.theory``), ``one_zone`` (Ren's stochastic medium, vertical axis),
``kinematic`` (one_zone with alpha = 1) and ``ellipse`` (Janelid-Kvapil). Nested:
kinematic in one_zone (alpha = 1) in two_zone (z_L above the top marker).
docs/laws.md derives and cites them.
"""

from __future__ import annotations

from pipeline.core.names import LAW_NAMES
from pipeline.model.laws.base import FlowLaw, Parameter
from pipeline.model.laws.ellipse import Ellipse
from pipeline.model.laws.kinematic import Kinematic
from pipeline.model.laws.one_zone import OneZone
from pipeline.model.laws.two_zone import TwoZone

NESTED_IN = {"kinematic": "one_zone", "one_zone": "two_zone"}  # smaller law -> the law it is nested in


def make_law(name: str, *, z_l: float = 1.0, dip_deg: float = 90.0) -> FlowLaw:
    """The law called ``name``; z_l [L] and dip_deg matter to two_zone only."""
    if name == "two_zone":
        return TwoZone(z_l=float(z_l), dip_deg=float(dip_deg))
    laws = {"one_zone": OneZone, "kinematic": Kinematic, "ellipse": Ellipse}
    if name not in laws:
        raise ValueError(f"unknown flow law {name!r}; known: {', '.join(LAW_NAMES)}")
    return laws[name]()


__all__ = ["LAW_NAMES", "NESTED_IN", "FlowLaw", "Parameter", "make_law"]
