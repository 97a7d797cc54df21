"""How much of a fitted IEZ lies beyond the ore body's walls (pure).

The walls are straight lines rising at the dip from where they cross the drawpoint's level
(test.toml's ``footwall_x0`` and ``hanging_wall_x0``): the footwall x_F(z) = x_F0 + z cot(dip)
on the +x side of the ore, the hanging wall x_H(z) = x_H0 + z cot(dip) on the -x side.
Flowing ore cannot pass a wall: an IEZ whose outline crosses one describes a flow the
model could not have. ``beyond_share`` measures the area of the IEZ of a draw height H
(its outline at heights 0..H) beyond either wall, as a share of the IEZ's area; WALL_SHARE
is the check ``walls``'s limit. Lengths in one unit throughout (the fit's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.model.theory import TwoZoneParams, iez_outline

WALL_SHARE = 0.05  # an IEZ more than this share beyond a wall fails the check ``walls``
LEVELS = 400  # heights the area is integrated over, per draw height


@dataclass(frozen=True)
class Walls:
    """Where the walls cross the drawpoint's level [U]; None: not known."""

    footwall_x0: float | None
    hanging_wall_x0: float | None

    @property
    def known(self) -> bool:
        return self.footwall_x0 is not None or self.hanging_wall_x0 is not None


def beyond_share(height: float, params: TwoZoneParams, walls: Walls, levels: int = LEVELS) -> float:
    """The share of the IEZ of draw height ``height`` [U] that lies beyond a wall (NaN when
    the walls are not known or the outline is not finite)."""
    return outline_beyond_share(height, lambda h, z: iez_outline(h, z, params), params.cot_dip, walls, levels)


def outline_beyond_share(height: float, outline, cot_dip: float, walls: Walls, levels: int = LEVELS) -> float:
    """``beyond_share`` of any law's IEZ: ``outline(height, z)`` gives its (left, right) x at
    heights z [U]; the walls rise at the scheme's dip (``cot_dip``)."""
    if not walls.known:
        return math.nan
    z = (np.arange(levels) + 0.5) / levels * height  # midpoints: the area by the midpoint rule
    with np.errstate(all="ignore"):
        left, right = (np.asarray(v, float) for v in outline(height, z))
    ok = np.isfinite(left) & np.isfinite(right) & (right > left)
    if not ok.any():
        return math.nan
    z, left, right = z[ok], left[ok], right[ok]
    shift = z * cot_dip
    out = np.zeros(z.size)
    if walls.footwall_x0 is not None:
        out += np.clip(right - np.maximum(left, walls.footwall_x0 + shift), 0.0, None)
    if walls.hanging_wall_x0 is not None:
        out += np.clip(np.minimum(right, walls.hanging_wall_x0 + shift) - left, 0.0, None)
    return float(min(1.0, out.sum() / (right - left).sum()))


def beyond_shares(heights, params: TwoZoneParams, walls: Walls) -> np.ndarray:
    """``beyond_share`` for each draw height."""
    return np.array([beyond_share(float(h), params, walls) for h in heights], float)


def law_beyond_shares(heights, law, theta, dip_deg: float, walls: Walls) -> np.ndarray:
    """``outline_beyond_share`` of a fitted law (``pipeline.model.laws``; ``theta`` its
    parameters) for each draw height, the walls at ``dip_deg``."""
    cot = 0.0 if dip_deg == 90.0 else 1.0 / math.tan(math.radians(dip_deg))
    return np.array([outline_beyond_share(float(h), lambda hh, z: law.outline(hh, z, theta), cot, walls)
                     for h in heights], float)


def walls_reason(heights, shares) -> str | None:
    """The check ``walls``: None when no IEZ lies more than WALL_SHARE beyond a wall, else
    which draw heights and how much."""
    heights, shares = np.asarray(heights, float), np.asarray(shares, float)
    over = np.isfinite(shares) & (shares > WALL_SHARE)
    if not over.any():
        return None
    worst = int(np.nanargmax(np.where(over, shares, -1.0)))
    return (f"the IEZ reaches beyond a wall at {int(over.sum())} of {heights.size} draw heights "
            f"(up to {100 * shares[worst]:.0f} % of its area, at H = {heights[worst]:.3g}; limit "
            f"{100 * WALL_SHARE:.0f} %): the ore cannot flow there")
