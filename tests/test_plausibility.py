"""Plausibility warnings of one parsed test: each kind raised on a test made to show it,
none on the bundled sample data, and never a refusal."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.labfiles.plausibility import KINDS, check_test
from pipeline.labfiles.reader import find_test_folders, read_test_folder
from tests.labfiles import write_test_folder

SAMPLE_DATA = Path(__file__).parents[1] / "sample_data"
# a column above the drawpoint (x = 0), drawn bottom up, and markers left and right
PLAUSIBLE = [
    ("C1", 0.0, 50.0, 1),
    ("C2", 0.0, 100.0, 2),
    ("C3", 0.0, 150.0, 4),
    ("C4", 0.0, 300.0, None),
    ("L1", -200.0, 100.0, None),
    ("R1", 200.0, 100.0, None),
]
DRAWS = [(step, 2.0) for step in range(1, 7)]


def kinds(tmp_path, **overrides):
    overrides.setdefault("markers", PLAUSIBLE)
    overrides.setdefault("draws", DRAWS)
    record = read_test_folder(write_test_folder(tmp_path, **overrides))
    return [w.kind for w in check_test(record)], check_test(record)


def test_a_plausible_test_raises_nothing(tmp_path):
    assert kinds(tmp_path, model_x_min=-450.0, model_x_max=450.0, model_height=600.0)[0] == []


@pytest.mark.parametrize("folder", list(find_test_folders([SAMPLE_DATA])), ids=lambda p: p.name)
def test_sample_data_raise_no_warning(folder):
    assert check_test(read_test_folder(folder)) == []


def test_none_and_all_drawn(tmp_path):
    none = [(m, x, z, None) for m, x, z, _ in PLAUSIBLE]
    every = [(m, x, z, 6) for m, x, z, _ in PLAUSIBLE]
    assert kinds(tmp_path / "a", markers=none)[0] == ["none_drawn"]
    assert kinds(tmp_path / "b", markers=every)[0] == ["all_drawn"]


def test_step_mass_far_from_the_median_names_its_line(tmp_path):
    draws = [(1, 2.0), (2, 2.1), (3, 2000.0), (4, 1.9), (5, 2.0), (6, 1e-3)]
    found, warnings = kinds(tmp_path, draws=draws)
    assert found == ["step_mass", "step_mass"]
    assert (warnings[0].file, warnings[0].line, warnings[0].field) == ("draws.csv", 4, "mass")
    assert "step 3 weighs 2000 kg" in warnings[0].message and warnings[1].line == 7


def test_markers_outside_the_model_box(tmp_path):
    markers = [*PLAUSIBLE, ("FAR", 900.0, 100.0, None)]
    found, warnings = kinds(tmp_path, markers=markers, model_x_min=-450.0, model_x_max=450.0, model_height=250.0)
    assert found == ["outside_model"]
    w = warnings[0]
    assert (w.file, w.line, w.field) == ("markers.csv", 5, "z0")  # C4 at z0 = 300 mm comes first
    assert "2 of 7 markers lie outside the model" in w.message and "x0 = 900 mm" not in w.message
    assert kinds(tmp_path / "nobox", markers=markers)[0] == []  # no box given: nothing to check


def test_a_marker_drawn_before_the_one_below_it(tmp_path):
    markers = [("C1", 0.0, 50.0, 5), ("C2", 0.0, 100.0, 6), ("C3", 0.0, 300.0, 1), ("L1", -200.0, 100.0, None)]
    found, warnings = kinds(tmp_path, markers=markers)
    assert found == ["inconsistent_step"]
    assert (warnings[0].line, warnings[0].field) == (4, "step") and "first C3 in step 1" in warnings[0].message
    # the same inversion within a factor of the threshold is ordinary scatter
    assert kinds(tmp_path / "ok", markers=[("C1", 0.0, 50.0, 3), ("C2", 0.0, 300.0, 2), ("L", 9.0, 9.0, None)])[0] == []


def test_describe_is_one_line_naming_test_file_line_and_field(tmp_path):
    _, warnings = kinds(tmp_path, draws=[(1, 2.0), (2, 2.0), (3, 2000.0), (4, 2.0)])
    line = warnings[0].describe("T-1")
    assert line.startswith("warning T-1: draws.csv line 4, field mass: step 3 weighs") and "\n" not in line


def test_kinds_are_the_schema_kinds():
    from models import WARNING_KINDS

    assert tuple(KINDS) == tuple(WARNING_KINDS)


def test_unit_slips_compare_with_agreeing_stored_tests_only(tmp_path):
    from pipeline.labfiles.plausibility import StoredScale, unit_slips

    record = read_test_folder(write_test_folder(tmp_path, markers=PLAUSIBLE, draws=DRAWS))  # 12 kg, top 0.3 m
    same = [StoredScale("A", "D55-W40", 12.1, 0.3), StoredScale("B", "D55-W40", 11.9, 0.3)]
    assert unit_slips(record, "D55-W40", same) == []
    assert unit_slips(record, "D55-W40", []) == []
    # the stored tests disagree among themselves (one of them slipped): no reference to judge by
    assert unit_slips(record, "D55-W40", [StoredScale("A", "D55-W40", 0.012, 0.3), *same]) == []
    # ten times the scheme's mass: no mass unit makes a factor 10, so no unit is named
    (warning,) = unit_slips(record, "D55-W40", [StoredScale("A", "D55-W40", 1.2, 0.3)])
    assert warning.kind == "unit_slip" and warning.field == "mass_unit"
    assert warning.message == ("total mass 12 kg is 10 times its scheme's other tests (1.2 kg): a unit slip or a "
                               "typing error? (mass_unit is 'kg')")
    # another scheme's tests are the reference only when the test's own scheme has none
    (warning,) = unit_slips(record, "D55-W40", [StoredScale("C", "D55-W32", 12.0, 3.0)])
    assert warning.message == ("markers reach 0.3 m above the drawpoint, 1/10 of the tests of dip 55 in scheme "
                               "D55-W32 (3 m), and the test is alone in scheme D55-W40: length_unit 'mm' where 'cm' "
                               "was meant?")
