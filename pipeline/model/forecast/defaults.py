"""Each scheme's default ore geometry: a band of the scheme's dip and width (docs/forecast.md).

The band's walls dip at the scheme's dip, leaning towards +x as z rises (parallel to the
upper flow axis); its horizontal width is the scheme's ore width W; its bottom is the
drawpoint level z = 0 from x = -W/2 to x = +W/2, so the footwall passes through (W/2, 0)
and the drawpoint sits in the middle of the band's base; it reaches up to
``DEFAULT_TOP_M`` (0.6 m, the highest marker level of the lab layout). Written as the
TOML a user would write, so its hash is that text's and it can be saved as a file.
"""

from __future__ import annotations

import math

from pipeline.model.forecast.geometry import OreGeometry, parse_geometry

DEFAULT_TOP_M = 0.6
DEFAULT_NAME = "default"


def default_geometry_text(dip_deg: float, ore_width_m: float, top_m: float = DEFAULT_TOP_M) -> str:
    """The default geometry of a scheme as geometry-file text (lengths in m)."""
    cot = 0.0 if dip_deg >= 90 else 1.0 / math.tan(math.radians(dip_deg))
    half, shift = 0.5 * ore_width_m, top_m * cot
    pts = [(-half, 0.0), (half, 0.0), (half + shift, top_m), (-half + shift, top_m), (-half, 0.0)]
    ore = ", ".join(f"[{x!r}, {z!r}]" for x, z in (tuple(round(c, 12) for c in p) for p in pts))
    return (f"# default geometry of a {dip_deg:g} deg, {ore_width_m:g} m ore band (drawlab forecast)\n"
            f'name = "{DEFAULT_NAME}"\nlength_unit = "m"\nore = [{ore}]\n')


def default_geometry(dip_deg: float, ore_width_m: float) -> OreGeometry:
    """The scheme's default geometry, validated like a file."""
    return parse_geometry(default_geometry_text(dip_deg, ore_width_m), DEFAULT_NAME)
