"""The check ``walls``: the share of a fitted IEZ beyond the ore body's walls, against a cell count."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.analysis.walls import WALL_SHARE, Walls, beyond_share, beyond_shares, walls_reason
from pipeline.model.synthetic import table1_schemes
from pipeline.model.theory import iez_outline

P = table1_schemes()[0].params  # 55° / 40 cm, dm


def cell_count_share(height: float, walls: Walls, n: int = 1200) -> float:
    """The independent reference: cells of a fine x-z raster inside the IEZ and beyond a wall."""
    z = (np.arange(n) + 0.5) / n * height
    left, right = iez_outline(height, z, P)
    ok = np.isfinite(left) & np.isfinite(right)
    x = np.linspace(np.nanmin(left[ok]), np.nanmax(right[ok]), n)
    xx, zz = np.meshgrid(x, z[ok])
    inside = (xx >= left[ok][:, None]) & (xx <= right[ok][:, None])
    shift = zz * P.cot_dip
    beyond = np.zeros_like(inside)
    if walls.footwall_x0 is not None:
        beyond |= xx > walls.footwall_x0 + shift
    if walls.hanging_wall_x0 is not None:
        beyond |= xx < walls.hanging_wall_x0 + shift
    return float((inside & beyond).sum() / inside.sum())


@pytest.mark.parametrize("walls", [Walls(0.4, None), Walls(0.2, -2.0), Walls(None, -0.3), Walls(0.6, -0.6)])
def test_the_share_beyond_the_walls_matches_a_cell_count(walls):
    for height in (3.0, 5.0):
        assert beyond_share(height, P, walls) == pytest.approx(cell_count_share(height, walls), abs=0.004)


def test_walls_far_away_or_unknown_leave_nothing_beyond():
    assert beyond_share(5.0, P, Walls(50.0, -50.0)) == 0.0
    assert math.isnan(beyond_share(5.0, P, Walls(None, None)))


def test_the_check_fails_above_its_limit_and_says_where():
    heights = np.array([3.0, 4.0, 5.0])
    shares = beyond_shares(heights, P, Walls(0.15, None))
    assert np.all(shares > WALL_SHARE)
    reason = walls_reason(heights, shares)
    assert reason.startswith("the IEZ reaches beyond a wall at 3 of 3 draw heights (up to ")
    assert walls_reason(heights, beyond_shares(heights, P, Walls(20.0, -20.0))) is None
