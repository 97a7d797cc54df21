"""Layout texts for the stope tests: the forecast's default band as one sublevel, and a mine in m."""

from __future__ import annotations

from pipeline.model.theory import TwoZoneParams

PAPER_DM = TwoZoneParams(alpha=1.427, beta=0.663, alpha1=0.420, beta1=1.027, f=3.40, z_l=2.5, dip_deg=55.0)
LOG_SE = (0.009 / 1.434, 0.004 / 0.663, 0.150 / 0.548, 0.172 / 0.866, 0.053 / 3.432)


def band_layout(resolution: int = 48, cutoff: float = 0.5) -> str:
    """``drawlab forecast``'s default geometry of D55-W40 (a 0.4 m band up to 0.6 m, drawpoint in the middle)."""
    return f'''name = "band"
length_unit = "m"
[ore_body]
dip_deg = 55
width = 0.4
top = 0.6
[sublevels]
interval = 0.3
count = 1
offset = 0.2
cutoff = {cutoff}
[grid]
resolution = {resolution}
'''


def mine_layout(*, count: int = 4, interval: float = 12.0, offset: float = 5.0, resolution: int = 32,
                extra: str = "") -> str:
    """A 55 deg, 10 m wide ore body up to 15 m above sublevel 1, at 1:25 (a lab fit in dm)."""
    return f'''name = "mine"
length_unit = "m"
scale = 25
{extra}
[ore_body]
dip_deg = 55
width = 10
top = 15
[sublevels]
interval = {interval}
count = {count}
offset = {offset}
[grid]
resolution = {resolution}
'''
