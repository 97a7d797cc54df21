"""The layout file: what it means, and one-line refusals naming the key."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.model.stope.layout import LayoutError, load_layout, parse_layout
from tests.stope.layouts import mine_layout


def test_a_layout_by_dip_and_width_places_walls_drifts_and_slices():
    lay = parse_layout(mine_layout(), "x")
    cot = 1 / math.tan(math.radians(55))
    assert lay.name == "mine" and lay.length_unit == "m" and lay.scale == 25 and lay.count == 4
    assert lay.footwall.x(0.0) == 0.0 and lay.hanging_wall.x(0.0) == -10.0
    np.testing.assert_allclose(lay.levels, [0, -12, -24, -36])
    np.testing.assert_allclose(lay.drawpoints[:, 0], lay.levels * cot - 5.0)
    np.testing.assert_allclose(lay.slice_bounds(), [[0, 15], [-12, 0], [-24, -12], [-36, -24]])
    assert lay.is_ore(-5.0, 1.0) and not lay.is_ore(1.0, 1.0) and not lay.is_ore(-5.0, 16.0)
    assert lay.search is not None and lay.search.size == 100


def test_wall_lines_and_a_list_of_offsets():
    text = '''length_unit = "dm"
[ore_body]
footwall = [[0, 0], [7, 10]]
hanging_wall = [[-4, 0], [2, 10]]
top = 6
[sublevels]
interval = 3
count = 2
offset = [2, 1.5]
cutoff = 0.4
[search]
interval = [3, 2]
offset = [1]
cutoff = [0.5]
dilution_limit = 0.3
'''
    lay = parse_layout(text, "walls")
    assert lay.name == "walls" and lay.offsets == (2.0, 1.5) and lay.cutoff == 0.4
    assert lay.footwall.cot == pytest.approx(0.7) and lay.hanging_wall.cot == pytest.approx(0.6)
    assert lay.search.interval == (2.0, 3.0) and lay.search.dilution_limit == 0.3 and lay.search.size == 2


@pytest.mark.parametrize("change, key", [
    (("length_unit = \"m\"", "length_unit = \"ft\""), "length_unit"),
    (("width = 10", "width = -1"), "ore_body.width"),
    (("count = 4", "count = 0"), "sublevels.count"),
    (("count = 4", "count = 2.5"), "sublevels.count"),
    (("offset = 5.0", "offset = 11.0"), "sublevels.offset"),
    (("offset = 5.0", "offset = [1, 2]"), "sublevels.offset"),
    (("top = 15", "top = 0"), "ore_body.top"),
    (("dip_deg = 55", "dip_deg = 95"), "ore_body.dip_deg"),
    (("dip_deg = 55", "dip_deg = 55\nfootwall = [[0, 0], [1, 1]]"), "ore_body.footwall"),
    (("scale = 25", "scale = 0"), "scale"),
    (("scale = 25", "scale = 25\nore_grade = 1"), "waste_grade"),
    (("scale = 25", "scale = 25\ncolour = 1"), "colour"),
    (("[grid]", "[grid]\nspacing = 2"), "grid.spacing"),
    (("interval = 12.0", "interval = 12.0\ncutoff = 1.5"), "sublevels.cutoff"),
])
def test_bad_layouts_are_refused_naming_the_key(change, key):
    with pytest.raises(LayoutError) as err:
        parse_layout(mine_layout().replace(*change), "x")
    assert err.value.key == key and "\n" not in str(err.value)


def test_a_falling_wall_and_crossing_walls_are_refused():
    text = mine_layout().replace("dip_deg = 55\nwidth = 10", "footwall = [[0, 0], [-7, 10]]\nhanging_wall = [[-10, 0], [-17, 10]]")
    with pytest.raises(LayoutError, match="must rise towards"):
        parse_layout(text, "x")
    text = mine_layout().replace("dip_deg = 55\nwidth = 10", "footwall = [[0, 0], [7, 10]]\nhanging_wall = [[-10, 0], [9, 10]]")
    with pytest.raises(LayoutError, match="left of"):
        parse_layout(text, "x")


def test_load_layout_names_it_after_the_file_and_hashes_its_bytes(tmp_path):
    path = tmp_path / "stope_a.toml"
    path.write_text(mine_layout().replace('name = "mine"\n', ""))
    lay = load_layout(path)
    assert lay.name == "stope_a" and len(lay.sha256) == 64
