"""The parameters of the two-zone stochastic-medium draw model.

Zone A (z <= z_l) is free flow with flow parameters ``alpha``, ``beta`` (Eq. 1 of
Zhang, Tao & Zhu); zone B (z > z_l) is bent by the inclined upper wall of dip
``dip_deg`` and has ``alpha1``, ``beta1`` and the influence coefficient ``f`` (Eq. 2).

Lengths (``z_l`` and every coordinate passed alongside the parameters) are in one unit
of the caller's choosing; ``beta`` then has units of length**(2 - alpha) and ``beta1`` of
length**(2 - alpha1). ``f`` is a pure number: the paper describes it as the distance from
the upper flow axis to the wall, but in Eq. (2) it divides a density per unit length, so
only a dimensionless ``f`` keeps the equations consistent; it does not change with units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields


@dataclass(frozen=True, slots=True)
class TwoZoneParams:
    """Immutable, validated parameter set of the two-zone model.

    Parameters
    ----------
    alpha, beta : zone A flow parameters; alpha > 0 [-], beta > 0 [L**(2-alpha)].
    alpha1, beta1 : zone B flow parameters; alpha1 > 0 [-], beta1 > 0 [L**(2-alpha1)].
    f : zone B influence coefficient, > 0 [-] (the integral of P over x is 1/f in B).
    z_l : demarcation level on the flow axis, > 0 [L].
    dip_deg : dip of the inclined upper wall, in (0, 90] [degrees].
    """

    alpha: float
    beta: float
    alpha1: float
    beta1: float
    f: float
    z_l: float
    dip_deg: float

    def __post_init__(self) -> None:
        for fld in fields(self):
            value = getattr(self, fld.name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"{fld.name} must be a real number, got {value!r}") from None
            if not math.isfinite(value):
                raise ValueError(f"{fld.name} must be finite, got {value!r}")
            object.__setattr__(self, fld.name, value)
        for name in ("alpha", "beta", "alpha1", "beta1", "f", "z_l"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 < self.dip_deg <= 90.0:
            raise ValueError(f"dip_deg must lie in (0, 90], got {self.dip_deg!r}")

    @property
    def cot_dip(self) -> float:
        """cot(theta) [-]; exactly 0 for a vertical wall (dip 90 degrees)."""
        if self.dip_deg == 90.0:
            return 0.0
        return 1.0 / math.tan(math.radians(self.dip_deg))

    def scaled(self, factor: float) -> "TwoZoneParams":
        """The same physical model with lengths expressed in a unit ``factor`` times smaller.

        A length L in the old unit is ``L * factor`` in the new one (e.g. factor=10 from dm
        to cm). beta scales as length**(2 - alpha), beta1 as length**(2 - alpha1); f and
        the exponents are unchanged, and ln Q0 shifts by 2 ln(factor).
        """
        return TwoZoneParams(
            alpha=self.alpha,
            beta=self.beta * factor ** (2.0 - self.alpha),
            alpha1=self.alpha1,
            beta1=self.beta1 * factor ** (2.0 - self.alpha1),
            f=self.f,
            z_l=self.z_l * factor,
            dip_deg=self.dip_deg,
        )
