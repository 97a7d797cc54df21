"""Geometry files: accepted shapes and every refusal by name."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.model.forecast.defaults import default_geometry, default_geometry_text
from pipeline.model.forecast.geometry import GeometryError, load_geometry, parse_geometry

GOOD = 'length_unit = "cm"\nore = [[-20, 0], [20, 0], [60, 60], [20, 60], [-20, 0]]\n'


def refusal(text: str) -> GeometryError:
    with pytest.raises(GeometryError) as info:
        parse_geometry(text, "t")
    return info.value


def test_good_geometry_is_counter_clockwise_and_converts_units(tmp_path):
    path = tmp_path / "ore.toml"
    path.write_text(GOOD.replace("[[-20, 0], [20, 0], [60, 60], [20, 60]", "[[-20, 0], [20, 60], [60, 60], [20, 0]")
                    + "ore_grade = 1.2\nwaste_grade = 0.1\ncutoff = 0.4\n")
    g = load_geometry(path)
    assert g.name == "ore" and g.length_unit == "cm" and g.cutoff == 0.4 and g.ore_grade == 1.2
    assert g.area == pytest.approx(40 * 60) and g.area > 0  # clockwise input turned around
    np.testing.assert_allclose(g.in_unit("dm"), g.vertices / 10)
    assert len(g.sha256) == 64


@pytest.mark.parametrize("text, key, words", [
    (GOOD.replace("[20, 60], [-20, 0]]", "[20, 60]]"), "ore", "open"),
    ('length_unit = "cm"\nore = [[0, 0], [1, 1], [0, 0]]\n', "ore", "at least 3"),
    ('length_unit = "cm"\nore = [[0, 0], [2, 2], [2, 0], [0, 2], [0, 0]]\n', "ore", "self-intersecting"),
    ('length_unit = "cm"\nore = [[0, 0], [4, 0], [4, 4], [2, 0], [0, 4], [0, 0]]\n', "ore", "self-intersecting"),
    (GOOD.replace("[20, 0], [60, 60]", "[20, -1], [60, 60]"), "ore[1]", "below z = 0"),
    (GOOD.replace('"cm"', '"inch"'), "length_unit", "unknown unit"),
    (GOOD.replace('length_unit = "cm"\n', ""), "length_unit", "missing"),
    (GOOD + "colour = 3\n", "colour", "unknown key"),
    (GOOD + "cutoff = 1.5\n", "cutoff", "<= 1"),
    (GOOD + "cutoff = 0\n", "cutoff", "> 0"),
    (GOOD + "ore_grade = 2\n", "waste_grade", "both"),
    (GOOD + 'ore_grade = "high"\nwaste_grade = 0\n', "ore_grade", "number"),
    (GOOD.replace("[20, 0], [60, 60]", "[20, 0], [20, 0], [60, 60]"), "ore[2]", "repeats"),
    ('length_unit = "cm"\nore = "square"\n', "ore", "list of [x, z]"),
    ("length_unit = = 3\n", "toml", "line 1"),
])
def test_bad_geometry_is_refused_by_name(text, key, words):
    exc = refusal(text)
    assert exc.key == key and words in exc.reason, str(exc)


def test_default_geometry_is_the_stated_band():
    g = default_geometry(55.0, 0.40)
    v = g.in_unit("dm")
    assert g.name == "default" and g.area == pytest.approx(0.40 * 0.6)
    np.testing.assert_allclose(v[:2], [[-2, 0], [2, 0]], atol=1e-9)  # base centred on the drawpoint
    np.testing.assert_allclose(v[:, 1].max(), 6.0)
    slope = (v[2, 0] - v[1, 0]) / (v[2, 1] - v[1, 1])  # footwall through (W/2, 0) at the dip
    assert slope == pytest.approx(1 / np.tan(np.radians(55)))
    assert parse_geometry(default_geometry_text(55.0, 0.40), "x").sha256 == g.sha256
