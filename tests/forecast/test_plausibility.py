"""A forecast that runs but says nothing is marked: the ore out of the drawn quantities' reach,
an ore area implausible against the scheme's model (a length_unit slip named), a stop point at
the first draw; the documented example geometry raises none."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import text

from pipeline.model.forecast.defaults import default_geometry_text
from pipeline.model.forecast.geometry import parse_geometry
from pipeline.model.forecast.plausibility import ModelExtent, nearest_distance
from pipeline.model.forecast.scheme import ForecastInputs, compute, status_of, warnings_of
from pipeline.model.theory import TwoZoneParams
from pipeline.publish.report.data import read_report_data
from pipeline.publish.report.document import forecast_sections
from tests.forecast.test_store import PAPER, add_fitted_scheme, run

DOCS = Path(__file__).parents[2] / "docs" / "forecast.md"
SAMPLE_MODEL = ModelExtent(-4.5, 6.9, 6.0)  # dm: the box of the sample data's 55°/40 markers
FAR = 'length_unit = "m"\nore = [[50, 0], [60, 0], [60, 10], [50, 10], [50, 0]]\n'
MM_AS_CM = 'length_unit = "cm"\nore = [[-200, 0], [200, 0], [620, 600], [220, 600], [-200, 0]]\n'
LENS_OFF_THE_FLOOR = 'length_unit = "cm"\nore = [[-10, 30], [20, 25], [40, 50], [0, 60], [-10, 30]]\n'


def inputs(extent=SAMPLE_MODEL):
    params = TwoZoneParams(**PAPER, z_l=2.5, dip_deg=55.0)
    return ForecastInputs(1, "D55-W40", 55.0, 0.4, 1, "robust", "ok", "dm", params, None, 5.523,
                          model_extent=extent)


def warned(geometry_text, extent=SAMPLE_MODEL):
    geometry = parse_geometry(geometry_text, "g")
    fc = compute(inputs(extent), geometry, draws=60, samples=0, seed=0)
    return fc, warnings_of(inputs(extent), geometry, fc)


def test_an_ore_out_of_reach_is_named_with_the_unit_that_would_place_it():
    fc, found = warned(FAR)
    assert fc.recovery.max() == 0.0 and len(found) == 2
    area, reach = found
    assert area.startswith("ore area 1e+04 dm2 is 146 times the scheme's model section (11.4 x 6 dm")
    assert area.endswith("length_unit 'm' where 'cm' was meant?")  # 50-60 cm lies beside the markers
    assert reach.startswith("the ore lies outside the reach of the drawn quantities: recovery at most 0.000")
    assert "500 dm from the drawpoint" in reach
    status, _ = status_of(inputs(), fc, 0, found)
    assert status == "suspect"


def test_millimetres_declared_as_centimetres():
    _, found = warned(MM_AS_CM)
    assert found == ["ore area 2400 dm2 is 35.1 times the scheme's model section (11.4 x 6 dm, the box of its "
                     "markers): length_unit 'cm' where 'mm' was meant?"]


def test_a_stop_at_the_first_draw_says_it_tells_nothing_of_the_ore():
    fc, found = warned(LENS_OFF_THE_FLOOR)
    assert fc.stop_drawn == fc.drawn[0] and fc.dilution_entry.drawn == 0.0
    assert len(found) == 1 and found[0].startswith("the stop point is the first point of the curve")
    assert "waste touches the drawpoint" in found[0]


def test_the_default_band_and_the_documented_example_raise_nothing():
    _, found = warned(default_geometry_text(55.0, 0.4))
    assert found == []
    example = re.search(r"```toml\n(.*?)```", DOCS.read_text(), re.S).group(1)
    fc, found = warned(example)
    assert found == []
    assert fc.drawn[0] < fc.stop_drawn and fc.recovery_at_stop > 0.3  # a stop worth reading
    assert status_of(inputs(), fc, 0, found)[0] == "ok"


def test_without_a_model_extent_the_area_is_not_judged():
    _, found = warned(MM_AS_CM, extent=None)
    assert found == []


def test_nearest_distance():
    square = np.array([[3.0, 4.0], [5.0, 4.0], [5.0, 6.0], [3.0, 6.0]])
    assert nearest_distance(square) == pytest.approx(5.0)
    assert nearest_distance(np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])) == 0.0


def test_the_command_warns_stores_the_warning_and_marks_the_forecast(engine, db_url, tmp_path):
    add_fitted_scheme(engine, tmp_path)
    far = tmp_path / "far.toml"
    far.write_text(FAR)
    code, stdout, stderr = run("forecast", "--scheme", "D55-W40", "--db", db_url, "--out", tmp_path / "out",
                               "--geometry", far, "--draws", 30, "--samples", 0)
    assert code == 0, stderr
    lines = stdout.splitlines()
    assert any(line.startswith("warning: the ore lies outside the reach of the drawn quantities") for line in lines)
    assert any(line.startswith("status suspect") for line in lines)
    with engine.connect() as c:
        row = c.execute(text("SELECT status, message, warnings FROM forecast_summary WHERE geometry = 'far'")).one()
    assert row.status == "suspect" and "outside the reach" in row.warnings and "geometry warning" in row.message
    (section,) = forecast_sections([r for r in read_report_data(db_url).forecasts if r["geometry"] == "far"])
    assert section.table.rows[0][-1].text.startswith("ore area")  # the report shows the warnings first
    # the same scheme on its default band: nothing to warn of, NULL
    assert run("forecast", "--scheme", "D55-W40", "--db", db_url, "--out", tmp_path / "out", "--draws", 30,
               "--samples", 0)[0] == 0
    with engine.connect() as c:
        assert c.execute(text("SELECT warnings FROM forecast_summary WHERE geometry = 'default'")).scalar() is None


# The warnings are read by a user deciding whether to trust a forecast: their words are
# asserted in full, on geometries made to raise each one.
SMALL_FAR = 'length_unit = "m"\nore = [[50, 0], [51, 0], [51, 1], [50, 1], [50, 0]]\n'  # 1 m2, 50 m away
CM_AS_MM = 'length_unit = "mm"\nore = [[-2, 0], [2, 0], [6.2, 6], [2.2, 6], [-2, 0]]\n'  # 1/100 of MM_AS_CM


def test_an_ore_out_of_reach_with_a_plausible_area_says_so_in_full():
    fc, found = warned(SMALL_FAR)
    assert found == [f"the ore lies outside the reach of the drawn quantities: recovery at most 0.000 up to "
                     f"Q = {fc.drawn[-1]:.4g} dm2, the ore 500 dm from the drawpoint at its nearest: check the "
                     "ore's coordinates (the drawpoint at (0, 0)) and its length_unit"]
    # no model extent: no unit can be named, the reach warning still stands
    assert warned(SMALL_FAR, extent=None)[1] == found


def test_a_tiny_ore_is_a_part_of_the_model_and_the_declared_unit_is_never_the_answer():
    _, found = warned(CM_AS_MM)
    assert found == ["ore area 0.0024 dm2 is 1/2.85e+04 of the scheme's model section (11.4 x 6 dm, the box of "
                     "its markers): length_unit 'mm' where 'dm' was meant?"]


def test_the_stop_at_the_first_draw_reads_in_full():
    fc, found = warned(LENS_OFF_THE_FLOOR)
    assert found == [f"the stop point is the first point of the curve (Q = {fc.stop_drawn:.4g} dm2, recovery "
                     f"{fc.recovery_at_stop:.3f}): waste touches the drawpoint (the ore's base does not cover it), so "
                     "waste arrives first; read the recovery curve instead, or give an ore whose base covers the "
                     "drawpoint"]


def test_nearest_distance_of_a_small_ore_is_to_its_nearest_edge_not_a_diagonal():
    small = np.array([[-0.1, 0.1], [0.1, 0.1], [0.1, 0.3], [-0.1, 0.3]])
    assert nearest_distance(small) == pytest.approx(0.1)


def test_a_unit_slip_is_named_once_on_the_area_warning_or_on_the_reach_warning():
    # out of reach and implausibly large: the slip goes with the area, the reach warning stands alone
    _, (area, reach) = warned(FAR)
    assert reach.endswith("from the drawpoint at its nearest")
    # out of reach with a plausible area (2 x 2 m, 15 m away): read in dm it lies beside the markers
    _, found = warned('length_unit = "m"\nore = [[15, 0], [17, 0], [17, 2], [15, 2], [15, 0]]\n')
    assert len(found) == 1 and found[0].startswith("the ore lies outside the reach of the drawn quantities")
    assert found[0].endswith("at its nearest: length_unit 'm' where 'dm' was meant?")


def test_only_a_stop_at_the_first_point_warns_and_a_late_dilution_names_the_cutoff():
    import dataclasses

    from pipeline.model.forecast.plausibility import stop_at_first_point

    fc, _ = warned(LENS_OFF_THE_FLOOR)
    assert stop_at_first_point(dataclasses.replace(fc, stop_drawn=float(fc.drawn[1])), "dm") is None
    late = dataclasses.replace(fc, dilution_entry=dataclasses.replace(fc.dilution_entry, drawn=0.5 * fc.drawn[0]))
    assert stop_at_first_point(late, "dm") == (
        f"the stop point is the first point of the curve (Q = {fc.stop_drawn:.4g} dm2, recovery "
        f"{fc.recovery_at_stop:.3f}): the cutoff {fc.cutoff:g} is reached at the first draw; read the recovery curve "
        "instead, or give an ore whose base covers the drawpoint")
