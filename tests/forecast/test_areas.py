"""Recovery, dilution, waste fraction and dilution entry against a 0.5 mm cell count.

Lengths in dm (the fit unit of the sample data), so a 0.5 mm cell is 0.005 dm. The targets
of issue 14: |R - R_cells| and |D - D_cells| <= 0.005 on every point of the curve, the
dilution entry within 0.5 % of the smallest Q0 over the waste cells.
"""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.model.forecast.areas import iez_area_of_height, iez_areas, log_draw_height
from pipeline.model.forecast.curve import DRAW_TOP, forecast
from pipeline.model.forecast.defaults import default_geometry
from pipeline.model.theory import TwoZoneParams, iez_outline, log_apex_discharge, log_discharge
from tests.forecast.cellcount import CellCount

CELL = 0.005  # dm: 0.5 mm
PAPER = TwoZoneParams(alpha=1.427, beta=0.663, alpha1=0.420, beta1=1.027, f=3.40, z_l=2.5, dip_deg=55)
D45 = TwoZoneParams(alpha=1.343, beta=0.967, alpha1=0.439, beta1=0.880, f=2.90, z_l=2.09, dip_deg=45)
D55_W16 = TwoZoneParams(alpha=0.685, beta=5.761, alpha1=0.234, beta1=0.955, f=3.02, z_l=1.6, dip_deg=55)
U_SHAPE = np.array([[-3, 0], [3, 0], [3, 5], [1, 5], [1, 2], [-1, 2], [-1, 5], [-3, 5]], float)
LENS = np.array([[-1, 3], [2, 2.5], [4, 5], [0, 6]], float)  # not touching z = 0: waste at the drawpoint

CASES = {
    "band-D55-W40": (default_geometry(55, 0.40).in_unit("dm"), PAPER),
    "band-D55-W16": (default_geometry(55, 0.16).in_unit("dm"), D55_W16),
    "u-shape-D55": (U_SHAPE, PAPER),
    "lens-D45": (LENS, D45),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    vertices, params = CASES[request.param]
    top = DRAW_TOP * float(vertices[:, 1].max())  # the curves' last IEZ reaches this high
    levels = np.linspace(1e-3, top, 400)
    left, right = iez_outline(top, levels, params)
    x_lo = min(np.nanmin(left), vertices[:, 0].min()) - 0.1
    x_hi = max(np.nanmax(right), vertices[:, 0].max()) + 0.1
    cells = CellCount(vertices, params, (x_lo, x_hi), top + 0.1, CELL)
    return request.param, vertices, params, cells


def test_recovery_and_dilution_match_a_fine_cell_count_on_every_point(case):
    name, vertices, params, cells = case
    fc = forecast(vertices, params, draws=30)
    iez, ore = cells.areas(fc.drawn)
    ore_area = cells.ore.sum() * cells.cell_area
    recovery = ore / ore_area
    dilution = np.where(iez > 0, 1 - ore / np.maximum(iez, 1e-300), 0.0)
    assert np.abs(fc.recovery - recovery).max() <= 0.005, name
    assert np.abs(fc.dilution - dilution).max() <= 0.005, name
    np.testing.assert_allclose(fc.iez_area, iez, rtol=0.005)


def test_waste_fraction_matches_a_centred_cell_count_difference(case):
    name, vertices, params, cells = case
    fc = forecast(vertices, params, draws=10)
    # the last point is the IEZ reaching the ore's top, where w itself jumps: left out
    for q, w in zip(fc.drawn[3:-1], fc.waste_fraction[3:-1]):
        (i0, i1), (o0, o1) = cells.areas([0.97 * q, 1.03 * q])
        w_cells = 1 - (o1 - o0) / (i1 - i0)
        assert abs(w - w_cells) <= 0.03, (name, q, w, w_cells)


def test_dilution_entry_matches_the_smallest_discharge_over_waste_cells(case):
    name, vertices, params, cells = case
    entry = forecast(vertices, params, draws=5).dilution_entry
    cell_min = cells.min_waste_discharge()
    if name.startswith("lens"):
        assert entry.drawn == 0.0 and cell_min < 1e-3  # waste at the drawpoint: Q0 -> 0 there
        return
    # brute force: every waste cell, and 200001 points along each edge bordering waste
    # (the minimum can sit a millimetre above the floor, finer than the cells)
    t = np.linspace(0.0, 1.0, 200_001)
    edge_min = np.inf
    for a, b in zip(vertices, np.roll(vertices, -1, axis=0)):
        if a[1] == 0 and b[1] == 0:
            continue
        lq = log_discharge(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), params)
        edge_min = min(edge_min, float(np.exp(np.nanmin(lq))))
    brute = min(cell_min, edge_min)
    assert entry.drawn == pytest.approx(brute, rel=0.005)
    assert entry.drawn <= brute * (1 + 1e-9)


def test_iez_area_equals_the_drawn_quantity_in_zone_a():
    # In zone A the density integrates to 1 per level, the model conserves volume, and the
    # area of the IEZ is Q exactly (docs/forecast.md derives it with a Gamma integral).
    heights = np.array([0.3, 1.0, 2.0, 2.5])
    ratio = iez_area_of_height(heights, PAPER) / np.exp(log_apex_discharge(heights, PAPER))
    np.testing.assert_allclose(ratio, 1.0, rtol=1e-7)


def test_mass_balance_in_zone_b_matches_the_issue_and_a_cell_count():
    heights = np.array([4.0, 10.0])
    q = np.exp(log_apex_discharge(heights, PAPER))
    ratio = iez_area_of_height(heights, PAPER) / q
    np.testing.assert_allclose(ratio, [0.62, 0.39], atol=0.005)  # issue 14's figures
    left, right = iez_outline(4.0, np.linspace(1e-3, 4.0, 400), PAPER)
    cells = CellCount(np.array([[0, 9], [1, 9], [0, 10.0]]), PAPER, (np.nanmin(left) - 0.1, np.nanmax(right) + 0.1),
                      4.1, CELL)
    assert cells.areas([q[0]])[0, 0] / q[0] == pytest.approx(ratio[0], abs=0.002)


def test_draw_height_inverts_the_apex_discharge():
    heights = np.array([0.01, 1.0, 2.5, 2.5000001, 3.0, 12.0])
    np.testing.assert_allclose(np.exp(log_draw_height(log_apex_discharge(heights, PAPER), PAPER)), heights,
                               rtol=1e-12)


def test_no_ore_inside_before_the_iez_reaches_a_lens():
    a = iez_areas(np.log([0.01, 0.1]), LENS, D45)
    assert (a.ore == 0).all() and (a.iez > 0).all()
