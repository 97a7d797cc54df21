"""The DEM twin's multi-sublevel draw (``pipeline.labfiles.dem_stope``): a small stope on LAMMPS.

The ground below a sublevel stays put while it draws, each opening is cut under its
drawpoint, the draw stops at the first step whose waste share reaches the cut-off, and the
result round-trips through netCDF. Nothing here is timed."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from pipeline.labfiles.dem_stope import StopeDrawSettings, result_dataset, simulate_stope_draw

SMALL = StopeDrawSettings(seed=4, ore_width=10, hanging_side=6, interval=8, count=2, top=8, fill_height=16,
                          step_grains=10)


@pytest.fixture(scope="module")
def small():
    return simulate_stope_draw(SMALL)


def test_each_sublevel_draws_only_from_above_its_level_and_stops_at_the_cut_off(small):
    r, s = small, SMALL
    assert r.ids.size > 300 and 0 < r.ore.sum() < r.ids.size
    for k in (1, 2):
        took = r.sublevel == k
        assert took.sum() >= s.step_grains
        assert np.all(r.y0[took] >= s.level(k))  # the ground below its level did not move
        ranks = np.sort(r.exit_rank[took])
        np.testing.assert_array_equal(ranks, np.arange(took.sum()))
        steps = np.asarray(r.step_waste[k - 1])
        assert r.stop_reason[k - 1] == "cut-off"
        assert steps[-1] >= s.cutoff and np.all(steps[:-1] < s.cutoff)
        assert took.sum() >= steps.size * s.step_grains
        first = took & (r.exit_rank < s.step_grains)
        assert r.ore[first].mean() > 0.8  # the draw starts in the ore above the drawpoint
    assert np.all(r.exit_rank[r.sublevel < 1] == -1)


def test_the_openings_are_cut_under_the_drawpoints(small):
    r, s = small, SMALL
    dev = r.sublevel == 0
    assert dev.sum() > 0
    under = np.zeros(r.ids.size, bool)
    for k in (1, 2):
        under |= ((np.abs(r.x0 - s.drawpoint_x(k)) < 0.5 * s.drawpoint_width + 0.5)
                  & (r.y0 < s.level(k)) & (r.y0 > s.level(k) - s.hole_depth))
    assert np.all(under[dev])
    np.testing.assert_allclose(r.drawpoint_y, [0.0, -8.0])
    np.testing.assert_allclose(r.drawpoint_x, [0.0, -8.0 / np.tan(np.radians(55.0))])


def test_ore_lies_between_the_walls_below_the_top():
    s = SMALL
    x = np.array([s.offset - 1.0, s.offset + 1.0, s.offset - s.ore_width + 1.0, 0.0])
    y = np.array([0.0, 0.0, 0.0, s.top + 0.5])
    np.testing.assert_array_equal(s.is_ore(x, y), [True, False, True, False])


def test_the_result_round_trips_through_netcdf(small, tmp_path):
    ds = result_dataset(small, d_m=0.005)
    ds.to_netcdf(tmp_path / "stope.nc")
    with xr.open_dataset(tmp_path / "stope.nc") as back:
        xr.testing.assert_identical(back.load(), ds)
    assert ds.attrs["interval"] == 8 and ds.sizes["sublevel"] == 2 and ds["drawn_by"].dtype == np.int32
