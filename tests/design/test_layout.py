"""Layout files: what they mean, and every refusal by the key at fault."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.model.design.layout import LayoutError, parse_layout

BASE = 'length_unit = "mm"\nmarkers_per_level = 5\nmarker_spacing = 20\n'


def test_levels_range_centred_on_the_flow_axis():
    lay = parse_layout(BASE + "first_level = 50\nlast_level = 300\nlevel_spacing = 50\nstep_mass = 500\n"
                       'mass_unit = "g"\ntotal_mass = 3000\nrepetitions = 4\n', "fine")
    assert lay.name == "fine" and lay.repetitions == 4
    assert lay.levels_m == pytest.approx((0.05, 0.1, 0.15, 0.2, 0.25, 0.3))
    assert lay.step_mass_kg == pytest.approx(0.5) and lay.total_mass_kg == pytest.approx(3.0)
    x, z = lay.positions_m(z_l_m=0.2, cot_dip=1.0)
    assert x.size == 30
    for level in (0.1, 0.3):  # below z_L centred on x = 0, above on (z - z_L) cot(dip)
        row = x[np.isclose(z, level)]
        assert row.mean() == pytest.approx(max(level - 0.2, 0.0))
        assert np.diff(row) == pytest.approx(np.full(4, 0.02))


def test_explicit_markers_centre_zero_and_the_draw():
    lay = parse_layout('length_unit = "cm"\nmarkers = [[-1, 5], [0, 5], [2.5, 10]]\nstep_mass = 2\ntotal_mass = 5\n', "x")
    x, z = lay.positions_m(0.2, 1.0)
    assert x == pytest.approx([-0.01, 0.0, 0.025]) and z == pytest.approx([0.05, 0.05, 0.1])
    assert lay.cumulative_mass_kg() == pytest.approx([2, 4, 5])
    zero = parse_layout(BASE + 'levels = [300]\ncentre = "zero"\n', "z")
    assert zero.positions_m(0.1, 1.0)[0].mean() == pytest.approx(0.0)


def test_parameters_table():
    lay = parse_layout(BASE + "levels = [50]\n[parameters]\nalpha = 1.4\nbeta = 0.66\nalpha1 = 0.42\nbeta1 = 1.0\n"
                       'f = 3.4\nsigma = 0.12\nz_l = 2.5\nunit = "dm"\np_lost = 0.05\n', "p")
    assert lay.parameters["alpha1"] == 0.42 and lay.parameters["p_lost"] == 0.05 and lay.parameters["unit"] == "dm"


REFUSED = [
    ("markers_per_level = 5\nmarker_spacing = 20\n", "levels"),
    (BASE + "levels = []\n", "levels"),
    (BASE + "levels = [50, 50]\n", "levels"),
    (BASE + 'levels = [50, "high"]\n', "levels"),
    (BASE + "levels = [-50]\n", "levels"),
    (BASE + "levels = [50]\nfirst_level = 50\n", "levels"),
    (BASE + "first_level = 50\nlast_level = 100\n", "level_spacing"),
    (BASE + "first_level = 150\nlast_level = 100\nlevel_spacing = 10\n", "last_level"),
    (BASE + "first_level = 50\nlast_level = 100\nlevel_spacing = 0\n", "level_spacing"),
    ('levels = [50]\nmarker_spacing = 20\n', "markers_per_level"),
    ('levels = [50]\nmarkers_per_level = 5\n', "marker_spacing"),
    ('levels = [50]\nmarkers_per_level = 2.5\nmarker_spacing = 20\n', "markers_per_level"),
    (BASE + 'levels = [50]\ncentre = "left"\n', "centre"),
    (BASE + "levels = [50]\nmarkers = [[0, 50]]\n", "markers"),
    ("markers = []\n", "markers"),
    ("markers = [[0, 50, 1]]\n", "markers[0]"),
    ("markers = [[0, -5]]\n", "markers[0].z"),
    ("markers = [[0, 5], [0, 5]]\n", "markers"),
    ('length_unit = "ft"\nlevels = [50]\nmarkers_per_level = 5\nmarker_spacing = 20\n', "length_unit"),
    (BASE + 'levels = [50]\nmass_unit = "lb"\n', "mass_unit"),
    (BASE + "levels = [50]\nstep_mass = 3\ntotal_mass = 2\n", "step_mass"),
    (BASE + "levels = [50]\nstep_mass = -1\n", "step_mass"),
    (BASE + "levels = [50]\ntotal_mass = nan\n", "total_mass"),
    (BASE + "levels = [50]\nrepetitions = 0\n", "repetitions"),
    (BASE + "levels = [50]\nrepetitions = true\n", "repetitions"),
    (BASE + "levels = [50]\nmarker_count = 3\n", "marker_count"),
    (BASE + 'levels = [50]\nname = "as_tested"\n', "name"),
    (BASE + 'levels = [50]\nname = "' + "n" * 94 + '"\n', "name"),  # greedy:NAME must fit 100 characters
    (BASE + "levels = [50]\n[parameters]\nalpha = 1\n", "parameters.beta"),
    (BASE + "levels = [50]\n[parameters]\nalpha = 1\nbeta = 1\nalpha1 = 1\nbeta1 = 1\nf = 1\nsigma = 0.1\n"
     "z_l = 2\ngamma = 3\n", "parameters.gamma"),
    (BASE + "levels = [50]\n[parameters]\nalpha = 1\nbeta = 1\nalpha1 = 1\nbeta1 = 1\nf = 1\nsigma = 0.1\n"
     "z_l = 2\np_misread = 0.7\n", "parameters.p_misread"),
    (BASE + "levels = [50\n", "toml"),
]


@pytest.mark.parametrize("text, key", REFUSED)
def test_a_bad_layout_is_refused_by_name(text, key):
    with pytest.raises(LayoutError) as err:
        parse_layout(text, "bad")
    assert err.value.key == key
    assert str(err.value).startswith(f"{key}: ") and "\n" not in str(err.value)
    assert isinstance(err.value, ValueError)
