"""The tracker against the forecast, its own mass balance, the lattice and the law's kinematics.

Recovery-style checks (docs/stope.md, Checks): one sublevel on the forecast's geometry gives
``drawlab forecast``'s R and D within 0.005; the cells' drawn area per increment matches the
law's IEZ; a lattice twice as fine moves the cumulative recovery by less than 0.005.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.model.forecast.curve import forecast
from pipeline.model.forecast.defaults import default_geometry
from pipeline.model.stope.counting import cell_fraction, cumulative, spreads
from pipeline.model.stope.kinematics import area_ratio, deformation, gradients
from pipeline.model.stope.layout import DEFAULT_RESOLUTION, parse_layout
from pipeline.model.stope.track import mine_params, run_layout, split_cells
from pipeline.model.theory import drawn_funnel, log_discharge
from tests.stope.layouts import PAPER_DM, band_layout, mine_layout


def test_one_sublevel_on_the_forecast_geometry_gives_the_forecasts_recovery_and_dilution():
    fc = forecast(default_geometry(55.0, 0.40).in_unit("dm"), PAPER_DM, draws=400, samples=0, seed=0)
    lay = parse_layout(band_layout(48), "band")
    run = run_layout(lay, mine_params(PAPER_DM, "dm", lay))  # the law in m: 1:1, dm -> m
    s = run.sublevels[0]
    assert s.reached
    assert s.stop * 100 == pytest.approx(fc.stop_drawn, rel=0.01)  # m2 -> dm2
    assert abs(run.recovery()[0] - fc.recovery_at_stop) < 0.005
    assert abs(run.dilution()[0] - fc.dilution_at_stop) < 0.005
    assert run.ore_area_exact == pytest.approx(0.24)


def test_mass_balance_per_increment_and_at_the_stop():
    lay = parse_layout(band_layout(48), "band")
    run = run_layout(lay, mine_params(PAPER_DM, "dm", lay))
    assert run.balance_error()[0] < 0.005  # every increment up to the stop, against the law's IEZ
    assert run.balance_at_stop()[0] < 1e-4
    assert 0.45 < run.law_balance()[0] < 0.5  # the law's own: the IEZ is in zone B (docs/forecast.md: 0.48)
    lay = parse_layout(mine_layout(count=2, resolution=32), "mine")
    run = run_layout(lay, mine_params(PAPER_DM, "dm", lay))
    assert np.all(run.balance_at_stop() < 0.005)


def test_every_sublevels_increments_balance_at_the_default_resolution_because_stretched_cells_are_split():
    # Below sublevel 1 the cells arrive stretched by the draw above; taken whole, the next
    # draw counts them in lumps (about 1 % off at 56 cells); split first, within 0.5 %.
    lay = parse_layout(mine_layout(count=4, resolution=DEFAULT_RESOLUTION), "mine")
    params = mine_params(PAPER_DM, "dm", lay)
    whole = run_layout(lay, params, split=False, details=False)
    split = run_layout(lay, params, details=False)
    assert np.max(whole.balance_error()[1:]) > 0.006
    assert np.all(split.balance_error() < 0.005), split.balance_error()
    assert abs(split.recovery_cum()[-1] - whole.recovery_cum()[-1]) < 0.002


def test_split_cells_keep_each_cells_mass_area_label_and_centre():
    lay = parse_layout(mine_layout(count=2, resolution=16), "mine")
    pts = run_layout(lay, mine_params(PAPER_DM, "dm", lay)).points
    rng = np.random.default_rng(5)
    ids = rng.choice(np.flatnonzero(pts.mass > 0), 40, replace=False)
    m1, m2 = rng.integers(1, 5, ids.size), rng.integers(1, 5, ids.size)
    before = {k: getattr(pts, k).copy() for k in ("x0", "z0", "x", "z", "mass", "ore", "side", "jacobian", "e")}
    n0 = pts.size
    kids = split_cells(pts, ids, m1, m2)
    assert kids.size == np.sum(m1 * m2) and pts.size == n0 + kids.size - ids.size
    parent = np.repeat(ids, m1 * m2)
    for k in ("x0", "z0", "x", "z"):  # the children's centre is the parent's, at the start and now
        centre = np.bincount(parent, getattr(pts, k)[kids], minlength=n0)[ids] / (m1 * m2)
        np.testing.assert_allclose(centre, before[k][ids], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.bincount(parent, pts.mass[kids], minlength=n0)[ids], before["mass"][ids], rtol=1e-12)
    np.testing.assert_allclose(np.bincount(parent, pts.side[kids] ** 2, minlength=n0)[ids], before["side"][ids] ** 2,
                               rtol=1e-12)
    area = pts.e[0] * pts.e[3] - pts.e[1] * pts.e[2]  # the current parallelogram's area, in h**2
    area0 = before["e"][0] * before["e"][3] - before["e"][1] * before["e"][2]
    np.testing.assert_allclose(np.bincount(parent, area[kids], minlength=n0)[ids], area0[ids], rtol=1e-12)
    assert np.array_equal(pts.ore[kids], before["ore"][parent])
    assert np.array_equal(pts.jacobian[kids], before["jacobian"][parent])
    untouched = np.setdiff1d(np.arange(n0), ids)
    assert np.array_equal(pts.x[untouched], before["x"][untouched])


def test_a_lattice_twice_as_fine_changes_the_cumulative_recovery_by_less_than_0005():
    out = []
    for res in (24, 48):
        lay = parse_layout(mine_layout(count=3, resolution=res), "mine")
        out.append(run_layout(lay, mine_params(PAPER_DM, "dm", lay), details=False))
    assert abs(out[0].recovery_cum()[-1] - out[1].recovery_cum()[-1]) < 0.005
    assert abs(out[0].dilution_cum()[-1] - out[1].dilution_cum()[-1]) < 0.005


def test_ore_drawn_and_left_add_up_to_the_ore_in_place_and_the_fates_to_each_cells_mass():
    lay = parse_layout(mine_layout(count=3, resolution=24), "mine")
    run = run_layout(lay, mine_params(PAPER_DM, "dm", lay))
    drawn = sum(s.ore_drawn for s in run.sublevels)
    assert drawn + run.sublevels[-1].ore_left == pytest.approx(run.ore_in_place, rel=1e-12)
    full = run.points.side ** 2 * run.points.h ** 2
    np.testing.assert_allclose(run.fates.sum(axis=0) + run.points.mass, full, rtol=1e-9, atol=1e-15)
    assert run.ore_in_place == pytest.approx(run.ore_area_exact, rel=0.01)
    assert run.edge_drawn == 0.0


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(count=st.integers(1, 3), interval=st.floats(6.0, 16.0), offset=st.floats(0.5, 9.5),
       cutoff=st.floats(0.2, 0.9))
def test_recovery_and_dilution_stay_fractions_and_the_ore_adds_up(count, interval, offset, cutoff):
    text = mine_layout(count=count, interval=interval, offset=offset, resolution=12).replace(
        f"offset = {offset}", f"offset = {offset}\ncutoff = {cutoff}")
    lay = parse_layout(text, "h")
    run = run_layout(lay, mine_params(PAPER_DM, "dm", lay), exact=False)
    for name in ("recovery_cum", "dilution_cum", "dilution"):
        v = getattr(run, name)()
        assert np.all((v >= -1e-12) & (v <= 1 + 1e-12)), (name, v)
    assert np.all(run.recovery() >= 0)  # of its own slice: above 1 when it recovers ore left above
    drawn = sum(s.ore_drawn for s in run.sublevels)
    assert drawn + run.sublevels[-1].ore_left == pytest.approx(run.ore_in_place, rel=1e-9)
    assert all(s.ore_left_footwall <= s.ore_left + 1e-12 for s in run.sublevels)


# --- the law's kinematics and the cells' counting --------------------------------------

def test_the_draw_moves_along_traces_and_composes():
    rng = np.random.default_rng(3)
    x, z = rng.uniform(-3, 5, 50), rng.uniform(0.3, 8, 50)
    q0 = np.exp(log_discharge(x, z, PAPER_DM))
    q1, q2 = 0.3 * q0, 0.4 * q0
    x1, z1 = drawn_funnel(x, z, q1, PAPER_DM)
    x12, z12 = drawn_funnel(x1, z1, q2, PAPER_DM)
    xa, za = drawn_funnel(x, z, q1 + q2, PAPER_DM)
    np.testing.assert_allclose(x12, xa, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(z12, za, rtol=1e-9)
    np.testing.assert_allclose(np.exp(log_discharge(xa, za, PAPER_DM)), q0 - q1 - q2, rtol=1e-9)


def test_the_deformation_gradient_in_closed_form_matches_finite_differences():
    rng = np.random.default_rng(5)
    x, z = rng.uniform(-3, 5, 12), rng.uniform(0.3, 8, 12)
    q = 0.9 * np.exp(log_discharge(x, z, PAPER_DM))
    xn, zn = drawn_funnel(x, z, q, PAPER_DM)
    e = 1e-6
    for i in range(x.size):
        old, new = gradients(x[i:i + 1], z[i:i + 1], PAPER_DM), gradients(xn[i:i + 1], zn[i:i + 1], PAPER_DM)
        f = np.array(deformation(old, new, math.log(q[i]))).reshape(2, 2)
        num = np.empty((2, 2))
        for j, (ddx, ddz) in enumerate(((e, 0.0), (0.0, e))):
            hi = np.array(drawn_funnel(x[i] + ddx, z[i] + ddz, q[i], PAPER_DM))
            lo = np.array(drawn_funnel(x[i] - ddx, z[i] - ddz, q[i], PAPER_DM))
            num[:, j] = (hi - lo) / (2 * e)
        np.testing.assert_allclose(f, num, rtol=1e-5, atol=1e-7 * np.abs(num).max())
        det = area_ratio(old, new, math.log(q[i]))[0]
        assert det == pytest.approx(np.linalg.det(f), rel=1e-7)
        if z[i] <= PAPER_DM.z_l or zn[i] > PAPER_DM.z_l:  # within one zone the law keeps areas
            assert det == pytest.approx(1.0, rel=1e-8)


def test_cell_counting_matches_brute_force_and_monte_carlo():
    rng = np.random.default_rng(0)
    mu, a1, a2, w = rng.normal(0, 2, 500), rng.uniform(0, 1, 500), rng.uniform(0, 1, 500), rng.uniform(0.5, 1, 500)
    a, b = spreads(a1, a2)
    levels = np.sort(rng.normal(0, 2, 40))
    brute = np.array([np.sum(w * cell_fraction(c, mu, a, b)) for c in levels])
    np.testing.assert_allclose(cumulative(levels, mu, a, b, [w])[0], brute, rtol=1e-9, atol=1e-9)
    u = rng.uniform(-0.5, 0.5, (2, 400_000))
    assert np.mean(0.3 + 0.7 * u[0] + 0.2 * u[1] <= 0.5) == pytest.approx(cell_fraction(0.5, 0.3, 0.7, 0.2), abs=3e-3)
