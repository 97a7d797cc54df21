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


# The warnings are what a user reads at ingest: their words, files, lines and fields are
# asserted in full, and each threshold on its edge (where the rule says "more than").


def test_each_warning_reads_in_full(tmp_path):
    none = [(m, x, z, None) for m, x, z, _ in PLAUSIBLE]
    every = [(m, x, z, 6) for m, x, z, _ in PLAUSIBLE]
    (w,) = kinds(tmp_path / "a", markers=none)[1]
    assert w.describe("T") == ("warning T: markers.csv, field step: none of the 6 markers was drawn "
                               "(an empty step column?)")
    (w,) = kinds(tmp_path / "b", markers=every)[1]
    assert w.describe("T") == ("warning T: markers.csv, field step: all 6 markers were drawn "
                               "(undrawn markers have an empty step cell)")
    markers = [*PLAUSIBLE, ("FAR", 900.0, 100.0, None)]
    (w,) = kinds(tmp_path / "c", markers=markers, model_x_min=-450.0, model_x_max=450.0)[1]
    assert w.describe("T") == ("warning T: markers.csv line 8, field x0: 1 of 7 markers lie outside the model "
                               "(x -450 mm .. 450 mm, z 0 .. ? in test.toml), first FAR at x0 = 900 mm, z0 = 100 mm")
    (w,) = kinds(tmp_path / "d", markers=markers, model_height=250.0)[1]
    assert w.message.startswith("1 of 7 markers lie outside the model (x ? .. ?, z 0 .. 250 mm in test.toml)")
    draws = [(1, 2.0), (2, 2.0), (3, 2000.0), (4, 2.0)]
    (w,) = kinds(tmp_path / "e", draws=draws)[1]
    assert w.message == ("step 3 weighs 2000 kg, 1e+03 times the median step (2 kg): a unit slip (g and kg) "
                         "or a typing error?")


def test_a_warning_without_file_or_line_says_only_what_it_knows():
    from pipeline.labfiles.plausibility import PlausibilityWarning

    assert PlausibilityWarning("k", "what").describe("T") == "warning T: what"
    assert PlausibilityWarning("k", "what", "test.toml", 3).describe("T") == "warning T: test.toml line 3: what"


def test_a_record_without_line_numbers_gets_warnings_without_them(tmp_path):
    import dataclasses

    markers = [("C1", 0.0, 50.0, 5), ("C2", 0.0, 100.0, 6), ("C3", 0.0, 300.0, 1), ("L1", -200.0, 100.0, None)]
    record = read_test_folder(write_test_folder(tmp_path, markers=markers))
    (w,) = check_test(dataclasses.replace(record, marker_lines=None, draw_lines=None))
    assert (w.kind, w.file, w.line) == ("inconsistent_step", "markers.csv", None)


def test_step_masses_at_ten_times_the_median_are_not_flagged_and_three_steps_are_judged(tmp_path):
    # exactly 10 x and 1/10 of the median (2 kg): the rule says "more than"
    assert kinds(tmp_path / "edge", draws=[(1, 2.0), (2, 2.0), (3, 2.0), (4, 20.0), (5, 0.2)])[0] == []
    # three steps already give a median to judge by
    three = [(m, x, z, None if s is None else min(s, 3)) for m, x, z, s in PLAUSIBLE]
    found, warnings = kinds(tmp_path / "three", markers=three, draws=[(1, 2.0), (2, 2.0), (3, 2000.0)])
    assert found == ["step_mass"] and warnings[0].line == 4


def test_a_marker_on_the_model_box_is_inside_and_one_beyond_its_low_side_is_outside(tmp_path):
    on_edges = [*PLAUSIBLE, ("LOW", -450.0, 100.0, None), ("HIGH", 450.0, 100.0, None), ("TOP", 0.0, 600.0, None)]
    box = dict(model_x_min=-450.0, model_x_max=450.0, model_height=600.0)
    assert kinds(tmp_path / "edges", markers=on_edges, **box)[0] == []
    (w,) = kinds(tmp_path / "low", markers=[*PLAUSIBLE, ("W", -451.0, 100.0, None)], **box)[1]
    assert (w.kind, w.field) == ("outside_model", "x0") and "first W at x0 = -451 mm" in w.message


def test_an_inconsistent_step_names_the_count_and_a_partner_never_drawn(tmp_path):
    # steps of 2 kg: A (step 1) left at 2 kg; B below it never drawn (the total, 12 kg, > 5 x 2 kg)
    markers = [("B", 0.0, 50.0, None), ("A", 0.0, 300.0, 1), ("A2", 0.0, 400.0, 2), ("L1", -200.0, 100.0, 3)]
    (w,) = kinds(tmp_path / "never", markers=markers)[1]
    assert w.describe("T") == ("warning T: markers.csv line 3, field step: 1 drawn marker left long before a "
                               "marker between it and the drawpoint: first A in step 1, B (closer to the drawpoint) "
                               "never drawn; a mistyped step or position?")
    markers = [("B", 0.0, 50.0, 6), ("A", 0.0, 300.0, 1), ("A2", 0.0, 310.0, 1), ("L1", -200.0, 100.0, None)]
    (w,) = kinds(tmp_path / "two", markers=markers)[1]
    assert w.message.startswith("2 drawn markers left long before") and "B (closer to the drawpoint) in step 6" in w.message


def test_an_inconsistent_step_at_the_thresholds_edges(tmp_path):
    # B left at exactly 5 x the mass A left at (10 kg against 2 kg): not more than, no warning
    markers = [("B", 0.0, 0.05, 5), ("A", 0.0, 0.3, 1), ("L1", -0.2, 0.1, None)]
    assert kinds(tmp_path / "factor", markers=markers, length_unit="m")[0] == []
    # B at exactly 0.7 of A's distance still lies between A and the drawpoint
    markers = [("B", 0.0, 0.7, 6), ("A", 0.0, 1.0, 1), ("L1", -0.2, 0.1, None)]
    assert kinds(tmp_path / "near", markers=markers, length_unit="m")[0] == ["inconsistent_step"]


def _scale(test_id, scheme, mass, top):
    from pipeline.labfiles.plausibility import StoredScale

    return StoredScale(test_id, scheme, mass, top)


def test_unit_slip_messages_name_unit_file_and_field(tmp_path):
    from pipeline.labfiles.plausibility import unit_slips

    record = read_test_folder(write_test_folder(tmp_path, markers=PLAUSIBLE, draws=DRAWS))  # 12 kg, top 0.3 m
    # 1000 x the scheme's mass: mass_unit g read as kg
    (w,) = unit_slips(record, "D55-W40", [_scale("A", "D55-W40", 0.012, 0.3)])
    assert (w.kind, w.file, w.line, w.field) == ("unit_slip", "test.toml", None, "mass_unit")
    assert w.message == ("total mass 12 kg is 1000 times its scheme's other tests (0.012 kg): mass_unit 'kg' where "
                         "'g' was meant?")
    # 1/100 of the scheme's height, with its own tests: no "alone"
    (w,) = unit_slips(record, "D55-W40", [_scale("A", "D55-W40", 12.0, 30.0)])
    assert (w.kind, w.file, w.line, w.field) == ("unit_slip", "test.toml", None, "length_unit")
    assert w.message == ("markers reach 0.3 m above the drawpoint, 1/100 of its scheme's other tests (30 m): "
                         "length_unit 'mm' where 'dm' was meant?")
    # 100 x, against two other schemes of the dip
    (w,) = unit_slips(record, "D55-W40", [_scale("C", "D55-W32", 0.12, 0.3), _scale("D", "D55-W48", 0.12, 0.3)])
    assert w.message == ("total mass 12 kg is 100 times the tests of dip 55 in schemes D55-W32, D55-W48 (0.12 kg): "
                         "a unit slip or a typing error? (mass_unit is 'kg')")


def test_unit_slips_judge_only_agreeing_positive_stored_values(tmp_path):
    from pipeline.labfiles.plausibility import unit_slips

    record = read_test_folder(write_test_folder(tmp_path, markers=PLAUSIBLE, draws=DRAWS))  # 12 kg, top 0.3 m
    # a stored test without mass (0) is left out, not taken as a disagreeing reference
    assert [w.field for w in unit_slips(record, "S", [_scale("A", "S", 0.0, 0.3), _scale("B", "S", 1.2, 0.3)])] \
        == ["mass_unit"]
    # two of three agree on 1.2 kg, the third not: the stored tests disagree, nothing is judged
    assert unit_slips(record, "S", [_scale(t, "S", m, 0.3) for t, m in (("A", 1.2), ("B", 1.2), ("C", 120.0))]) == []
    # exactly CONSISTENT (3) apart still agree (median 1 kg: 12 kg is 10 x and within the tolerance)
    assert [w.field for w in unit_slips(record, "S", [_scale("A", "S", 0.5, 0.3), _scale("B", "S", 1.5, 0.3)])] \
        == ["mass_unit"]
