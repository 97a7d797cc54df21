"""The reader/validator of test folders (docs/format.md): good input in SI units, bad input
refused with file, line and field; garbled files never raise anything but RecordError."""

from __future__ import annotations

import datetime as dt
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.labfiles.reader import TEST_FILES, RecordError, content_sha256, find_test_folders, read_test_folder
from tests.labfiles import Raw, default_markers, write_test_folder

HEADER = "marker_id,x0,z0,step\n"
DRAWS = "step,mass\n1,2.0\n2,2.5\n3,3.0\n"


def read_error(folder: Path) -> RecordError:
    with pytest.raises(RecordError) as caught:
        read_test_folder(folder)
    return caught.value


# --- good input ---------------------------------------------------------------------


def test_valid_folder_in_si_units(tmp_path):
    folder = write_test_folder(
        tmp_path,
        mass_unit="g",
        markers=[("A", -300.0, 50.0, 2), ("B", 0.0, 120.5, None)],
        draws=[(1, 1000.0), (2, 1500.0)],
    )
    record = read_test_folder(folder)
    assert record.test_id == "D55-W40-R1"
    assert record.ore_width_m == pytest.approx(0.4)
    assert record.model_thickness_m == pytest.approx(0.3)
    assert record.z_demarcation_m == pytest.approx(0.25)
    assert record.drawpoint_width_m == pytest.approx(0.12)
    assert record.date == dt.date(2018, 5, 14)
    assert record.scale == 25.0 and record.repetition == 1
    assert record.marker_ids == ["A", "B"]
    np.testing.assert_allclose(record.x0_m, [-0.3, 0.0])
    np.testing.assert_allclose(record.z0_m, [0.05, 0.1205])
    assert record.marker_steps == [2, None]
    np.testing.assert_allclose(record.draw_mass_kg, [1.0, 1.5])
    np.testing.assert_allclose(record.cumulative_mass_kg, [1.0, 2.5])
    assert record.marker_extra is None and record.draw_extra is None


@pytest.mark.parametrize("unit, divisor", [("mm", 1000), ("cm", 100), ("dm", 10), ("m", 1)])
def test_length_units(tmp_path, unit, divisor):
    record = read_test_folder(write_test_folder(tmp_path, length_unit=unit, ore_width=400.0))
    assert record.ore_width_m == pytest.approx(400.0 / divisor)


def test_optional_keys_may_be_left_out(tmp_path):
    folder = write_test_folder(tmp_path, z_demarcation=None, drawpoint_width=None, operator=None, notes=None)
    record = read_test_folder(folder)
    assert record.z_demarcation_m is None and record.operator is None


def test_comments_column_order_extra_columns_crlf_and_bom(tmp_path):
    markers = (
        "\ufeff# exported by the lab\r\n"
        "step,z0,note,marker_id,x0\r\n"
        "\r\n"
        "3,50.0,top left,A,-300\r\n"
        "  # a comment after spaces\r\n"
        ",60.0,\"a, quoted note\",B,-285\r\n"
    )
    draws = "# weighings\nmass,step,who\n2.0,2,x\n1.0,1,y\n3.0,3,z\n"
    record = read_test_folder(write_test_folder(tmp_path, markers_text=markers, draws_text=draws))
    assert record.marker_ids == ["A", "B"]
    assert record.marker_steps == [3, None]
    assert record.marker_extra == [{"note": "top left"}, {"note": "a, quoted note"}]
    np.testing.assert_allclose(record.draw_mass_kg, [1.0, 2.0, 3.0])  # sorted by step
    assert record.draw_extra == [{"who": "y"}, {"who": "x"}, {"who": "z"}]


def test_content_hash_covers_the_three_files(tmp_path):
    first = read_test_folder(write_test_folder(tmp_path / "a"))
    same = read_test_folder(write_test_folder(tmp_path / "b"))
    other = read_test_folder(write_test_folder(tmp_path / "c", draws=[(1, 2.0), (2, 2.0), (3, 2.0), (4, 2.0), (5, 2.0), (6, 2.1)]))
    assert first.content_sha256 == same.content_sha256 != other.content_sha256
    files = {name: (tmp_path / "a" / "D55-W40-R1" / name).read_bytes() for name in TEST_FILES}
    assert content_sha256(files) == first.content_sha256


def test_find_test_folders_walks_nested_batches(tmp_path):
    write_test_folder(tmp_path / "batch" / "2018", "T1", test_id="T1")
    write_test_folder(tmp_path / "batch" / "2019" / "deeper", "T2", test_id="T2")
    (tmp_path / "batch" / "2019" / "deeper" / "empty").mkdir()
    write_test_folder(tmp_path / "batch" / ".hidden", "T3", test_id="T3")
    lonely = tmp_path / "batch" / "2020" / "T4"
    lonely.mkdir(parents=True)
    (lonely / "markers.csv").write_text(HEADER)  # a test folder missing test.toml
    found = list(find_test_folders([tmp_path / "batch", tmp_path / "batch" / "2018" / "T1"]))
    assert [f.name for f in found] == ["T1", "T2", "T4"]  # sorted walk, each folder once
    assert list(find_test_folders([tmp_path / "batch" / "2018" / "T1" / "test.toml"]))[0].name == "T1"
    assert list(find_test_folders([tmp_path / "nowhere"])) == []


# --- bad input: every problem names file, line and field ---------------------------------

T, M, D = "test.toml", "markers.csv", "draws.csv"
MARKER_ROWS = "A,-300,50,1\nB,-285,60,\nC,-270,70,3\n"

BAD_CASES = {
    # name: (write_test_folder overrides, file, line, field, words in the reason)
    "dip as text": ({"dip_deg": Raw('"55"')}, T, 2, "dip_deg", "not a number"),
    "dip nan": ({"dip_deg": Raw("nan")}, T, 2, "dip_deg", "not a finite number"),
    "density inf": ({"bulk_density_kg_m3": Raw("inf")}, T, 7, "bulk_density_kg_m3", "not a finite number"),
    "repetition float": ({"repetition": 1.5}, T, 4, "repetition", "not a whole number"),
    "repetition zero": ({"repetition": 0}, T, 4, "repetition", "1.."),
    "repetition bool": ({"repetition": True}, T, 4, "repetition", "not a whole number"),
    "date as text": ({"date": "2018-05-14"}, T, 11, "date", "TOML date"),
    "date with time": ({"date": Raw("2018-05-14T10:00:00")}, T, 11, "date", "TOML date"),
    "unknown length unit": ({"length_unit": "inch"}, T, 5, "length_unit", "unknown unit 'inch'"),
    "unknown mass unit": ({"mass_unit": "lb"}, T, 6, "mass_unit", "unknown unit 'lb'"),
    "unit not text": ({"mass_unit": 1}, T, 6, "mass_unit", "not text"),
    "dip at repose": ({"dip_deg": 33.4}, T, 2, "dip_deg", "above repose_angle_deg"),
    "dip below repose": ({"dip_deg": 20.0}, T, 2, "dip_deg", "above repose_angle_deg"),
    "dip above 90": ({"dip_deg": 95.0}, T, 2, "dip_deg", "at most 90"),
    "density zero": ({"bulk_density_kg_m3": 0.0}, T, 7, "bulk_density_kg_m3", "above 0"),
    "thickness negative": ({"model_thickness": -300.0}, T, 8, "model_thickness", "above 0"),
    "width zero": ({"ore_width": 0.0}, T, 3, "ore_width", "above 0"),
    "scale zero": ({"scale": 0}, T, 10, "scale", "above 0"),
    "z_demarcation negative": ({"z_demarcation": -1.0}, T, 12, "z_demarcation", "above 0"),
    "huge integer": ({"scale": Raw("1" + "0" * 400)}, T, 10, "scale", "too large"),
    "missing key": ({"dip_deg": None}, T, None, "dip_deg", "required key is missing"),
    "missing test_id": ({"test_id": None}, T, None, "test_id", "required key is missing"),
    "empty test_id": ({"test_id": ""}, T, 1, "test_id", "empty"),
    "unknown key": ({"z_demarkation": 250.0}, T, 16, "z_demarkation", "unknown key"),
    "operator not text": ({"operator": 7}, T, 14, "operator", "not text"),
    "model box inverted": ({"model_x_min": 100.0, "model_x_max": -100.0}, T, 17, "model_x_max", "above model_x_min"),
    "model height zero": ({"model_height": 0.0}, T, 16, "model_height", "above 0"),
    "model_x_min as text": ({"model_x_min": "left"}, T, 16, "model_x_min", "not a number"),
    "walls inverted": ({"footwall_x0": 20.0, "hanging_wall_x0": 30.0}, T, 17, "hanging_wall_x0",
                       "below footwall_x0"),
    "footwall as text": ({"footwall_x0": "right"}, T, 16, "footwall_x0", "not a number"),
    "toml syntax": ({"toml_text": 'test_id = "X"\ndip_deg = 55.0\nore_width = = 3\n'}, T, 3, None, "not valid TOML"),
    "toml table value": ({"dip_deg": Raw("{ value = 55 }")}, T, 2, "dip_deg", "not a number"),
    "toml nul escape": ({"notes": Raw('"a\\u0000b"')}, T, 15, "notes", "NUL"),
    "text in number": ({"markers_text": HEADER + "A,-300,50,\nB,-285,abc,\n"}, M, 3, "z0", "'abc' is not a number"),
    "empty number": ({"markers_text": HEADER + "A,,50,\n"}, M, 2, "x0", "empty"),
    "nan in csv": ({"markers_text": HEADER + "A,nan,50,\n"}, M, 2, "x0", "not a finite number"),
    "inf in csv": ({"markers_text": HEADER + "A,1,-inf,\n"}, M, 2, "z0", "not a finite number"),
    "underscore number": ({"markers_text": HEADER + "A,1_000,50,\n"}, M, 2, "x0", "not a number"),
    "z0 zero": ({"markers_text": HEADER + "A,1,50,\nB,1,0,\n"}, M, 3, "z0", "above 0"),
    "z0 negative": ({"markers_text": HEADER + "A,1,-5,\n"}, M, 2, "z0", "above 0"),
    "duplicate marker id": ({"markers_text": HEADER + "A,1,50,\nB,2,50,\nA,3,50,\n"}, M, 4, "marker_id", "duplicate marker_id 'A' (first on line 2)"),
    "empty marker id": ({"markers_text": HEADER + "A,1,50,\n,2,50,\n"}, M, 3, "marker_id", "empty"),
    "marker step missing in draws": ({"markers_text": HEADER + "A,1,50,1\nB,1,60,4\n", "draws_text": DRAWS}, M, 3, "step", "step 4 does not exist in draws.csv"),
    "marker step text": ({"markers_text": HEADER + "A,1,50,x\n", "draws_text": DRAWS}, M, 2, "step", "not a whole step number"),
    "marker step fraction": ({"markers_text": HEADER + "A,1,50,2.5\n", "draws_text": DRAWS}, M, 2, "step", "not a whole step number"),
    "marker step zero": ({"markers_text": HEADER + "A,1,50,0\n", "draws_text": DRAWS}, M, 2, "step", "below 1"),
    "header without z0": ({"markers_text": "marker_id,x0,step\nA,1,\n"}, M, 1, "z0", "required column 'z0' is missing"),
    "duplicate column": ({"markers_text": "marker_id,x0,z0,x0,step\nA,1,2,3,\n"}, M, 1, "x0", "appears twice"),
    "unnamed column": ({"markers_text": "marker_id,x0,z0,step,\nA,1,2,,\n"}, M, 1, None, "no name"),
    "empty file": ({"markers_text": ""}, M, None, None, "empty"),
    "only comments": ({"markers_text": "# nothing here\n\n"}, M, None, None, "empty"),
    "header only": ({"markers_text": HEADER}, M, 1, None, "no data rows"),
    "truncated last line": ({"markers_text": HEADER + "A,1,50,\nB,1,6"}, M, 3, None, "has 3 fields, the header has 4"),
    "too many fields": ({"markers_text": HEADER + "A,1,50,,9\n"}, M, 2, None, "has 5 fields"),
    "not utf-8": ({"markers_text": (HEADER + "A,1,50,\nB\xe9,1,60,\n").encode("latin-1")}, M, 3, None, "not UTF-8"),
    "nul byte": ({"markers_text": HEADER + "A,1,50,\nB\0,1,60,\n"}, M, 3, None, "NUL"),
    "bad quoting": ({"markers_text": HEADER + 'A,1,50,\n"B"x,1,60,\n'}, M, 3, None, "not valid CSV"),
    "draws duplicate step": ({"draws_text": "step,mass\n1,2.0\n2,2.0\n2,2.0\n"}, D, 4, "step", "step 2 appears twice (first on line 3)"),
    "draws gap": ({"draws_text": "step,mass\n1,2.0\n2,2.0\n4,2.0\n"}, D, 4, "step", "step 3 is missing"),
    "draws start at 2": ({"draws_text": "step,mass\n2,2.0\n3,2.0\n"}, D, 3, "step", "step 1 is missing"),
    "draws step fraction": ({"draws_text": "step,mass\n1,2.0\n1.5,2.0\n"}, D, 3, "step", "not a whole step number"),
    "draws step empty": ({"draws_text": "step,mass\n1,2.0\n,2.0\n"}, D, 3, "step", "not a whole step number"),
    "draws mass zero": ({"draws_text": "step,mass\n1,2.0\n2,0\n"}, D, 3, "mass", "above 0"),
    "draws mass negative": ({"draws_text": "step,mass\n1,-2.0\n"}, D, 2, "mass", "above 0"),
    "draws mass text": ({"draws_text": "# c\nstep,mass\n1,two\n"}, D, 3, "mass", "'two' is not a number"),
    "draws masses overflow": ({"draws_text": "step,mass\n1,1e308\n2,1e308\n"}, D, None, "mass", "add up"),
    "draws header only": ({"draws_text": "step,mass\n"}, D, 1, None, "no data rows"),
    "draws missing mass column": ({"draws_text": "step,weight\n1,2.0\n"}, D, 1, "mass", "required column 'mass'"),
}


@pytest.mark.parametrize("case", list(BAD_CASES), ids=list(BAD_CASES))
def test_bad_input_names_file_line_and_field(tmp_path, case):
    overrides, file, line, field, words = BAD_CASES[case]
    overrides = {"markers_text": HEADER + MARKER_ROWS, "draws_text": DRAWS, **overrides}
    err = read_error(write_test_folder(tmp_path, "folder", **overrides))
    assert (err.file, err.line, err.field) == (file, line, field), str(err)
    assert words in err.reason
    message = str(err)
    assert "\n" not in message
    assert message.startswith(err.test_id or str(err.path))
    assert file in message
    if line is not None:
        assert f"line {line}" in message
    if field is not None:
        assert f"field {field}" in message


def test_message_format(tmp_path):
    folder = write_test_folder(tmp_path, markers_text=HEADER + "\n" * 12 + "A,1,abc,\n")
    assert str(read_error(folder)) == "D55-W40-R1: markers.csv line 14, field z0: 'abc' is not a number"


@pytest.mark.parametrize("missing", TEST_FILES)
def test_missing_file(tmp_path, missing):
    folder = write_test_folder(tmp_path)
    (folder / missing).unlink()
    err = read_error(folder)
    assert (err.file, err.line, err.field, err.reason) == (missing, None, None, "file is missing")


def test_a_folder_where_a_file_belongs(tmp_path):
    folder = write_test_folder(tmp_path)
    (folder / "draws.csv").unlink()
    (folder / "draws.csv").mkdir()
    assert read_error(folder).file == "draws.csv"


def test_error_before_test_id_is_known_names_the_path(tmp_path):
    folder = write_test_folder(tmp_path, "broken", toml_text="test_id = \n")
    err = read_error(folder)
    assert err.test_id is None and str(err).startswith(str(folder))


def test_record_error_survives_pickling():
    import pickle

    err = RecordError("some/folder", "markers.csv", 3, "z0", "bad", test_id="T")
    copy = pickle.loads(pickle.dumps(err))
    assert str(copy) == str(err) and copy.line == 3


# --- fuzzing: garbled files raise RecordError, or read as valid records ------------------

_VALID_FILES: dict[str, bytes] = {}


def valid_files() -> dict[str, bytes]:
    if not _VALID_FILES:
        with tempfile.TemporaryDirectory() as tmp:
            extra = "marker_id,x0,z0,step,note\n" + "".join(
                f"{m},{x},{z},{'' if s is None else s},n{i}\n" for i, (m, x, z, s) in enumerate(default_markers(8))
            )
            folder = write_test_folder(Path(tmp), markers_text="# comment\n" + extra)
            _VALID_FILES.update({name: (folder / name).read_bytes() for name in TEST_FILES})
    return _VALID_FILES


def mutate(data: bytes, kind: str, a: int, b: int, noise: bytes) -> bytes:
    """One garbling of a file's bytes; a, b pick positions, noise supplies new bytes."""
    lines = data.split(b"\n")
    i, j = a % max(len(lines), 1), b % max(len(lines), 1)
    position = a % (len(data) + 1)
    if kind == "replace bytes":
        return data[:position] + noise + data[position + len(noise) :]
    if kind == "insert bytes":
        return data[:position] + noise + data[position:]
    if kind == "truncate":
        return data[:position]
    if kind == "delete line":
        return b"\n".join(lines[:i] + lines[i + 1 :])
    if kind == "duplicate line":
        return b"\n".join(lines[: i + 1] + lines[i:])
    if kind == "swap lines":
        lines[i], lines[j] = lines[j], lines[i]
        return b"\n".join(lines)
    if kind == "swap fields":
        fields = lines[i].split(b",")
        k, m = a % len(fields), b % len(fields)
        fields[k], fields[m] = fields[m], fields[k]
        lines[i] = b",".join(fields)
        return b"\n".join(lines)
    if kind == "replace field":
        fields = lines[i].split(b",")
        fields[b % len(fields)] = noise
        lines[i] = b",".join(fields)
        return b"\n".join(lines)
    raise AssertionError(kind)


MUTATION = st.tuples(
    st.sampled_from(TEST_FILES),
    st.sampled_from(
        ["replace bytes", "insert bytes", "truncate", "delete line", "duplicate line", "swap lines", "swap fields", "replace field"]
    ),
    st.integers(0, 10_000),
    st.integers(0, 10_000),
    st.one_of(
        st.binary(max_size=12),
        st.sampled_from([b"nan", b"inf", b"-1", b"0", b"1e400", b"", b"#", b'"', b"\xff", b"\r", b"\x00", b"99", b"1.5", b"=", b"[x]", b";", b"\t", b"\xff\xfe", b"\xef\xbb\xbf", b"NA", b"1,5", b"Step"]),
        st.text(max_size=8).map(str.encode),
    ),
)


def check_record(record) -> None:
    """Invariants of a record read without error."""
    assert record.n_markers == len(record.x0_m) == len(record.z0_m) == len(record.marker_steps) >= 1
    assert np.isfinite(record.x0_m).all() and (record.z0_m > 0).all()
    assert record.n_steps >= 1 and (record.draw_mass_kg > 0).all()
    assert all(s is None or 1 <= s <= record.n_steps for s in record.marker_steps)
    assert len(set(record.marker_ids)) == record.n_markers
    assert record.repose_angle_deg < record.dip_deg <= 90
    assert math.isfinite(record.bulk_density_kg_m3) and record.bulk_density_kg_m3 > 0


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutations=st.lists(MUTATION, min_size=1, max_size=3))
def test_garbled_files_raise_only_record_error(mutations):
    files = dict(valid_files())
    for name, kind, a, b, noise in mutations:
        files[name] = mutate(files[name], kind, a, b, noise)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "T"
        folder.mkdir()
        for name, data in files.items():
            (folder / name).write_bytes(data)
        try:
            record = read_test_folder(folder)
        except RecordError as err:
            assert "\n" not in str(err)
            assert err.file in (*TEST_FILES, None)
            assert err.line is None or err.line >= 1
        else:
            check_record(record)


# --- files from Excel and European locales ---------------------------------------------

EXCEL_MARKERS = "Marker_ID;X0;Z0;Step\nA;-300,5;50,25;2\nB;0;120,5;\n"
EXCEL_DRAWS = "STEP ; Mass \n1;1,816\n2;2,5\n"


def test_semicolons_and_decimal_commas_are_read(tmp_path):
    record = read_test_folder(write_test_folder(tmp_path, markers_text=EXCEL_MARKERS, draws_text=EXCEL_DRAWS))
    np.testing.assert_allclose(record.x0_m, [-0.3005, 0.0])
    np.testing.assert_allclose(record.z0_m, [0.05025, 0.1205])
    assert record.marker_steps == [2, None]
    np.testing.assert_allclose(record.draw_mass_kg, [1.816, 2.5])


def test_utf16_tab_separated_excel_unicode_text(tmp_path):
    markers = EXCEL_MARKERS.replace(";", "\t").replace("\n", "\r\n")
    draws = EXCEL_DRAWS.replace(";", "\t").replace("\n", "\r\n")
    folder = write_test_folder(
        tmp_path, markers_text=markers.encode("utf-16"), draws_text=draws.encode("utf-16-be").join([b"\xfe\xff", b""])
    )
    record = read_test_folder(folder)
    assert record.marker_ids == ["A", "B"] and record.marker_steps == [2, None]
    np.testing.assert_allclose(record.draw_mass_kg, [1.816, 2.5])


def test_utf8_bom_and_old_mac_line_endings(tmp_path):
    markers = ("\ufeff" + HEADER + MARKER_ROWS).replace("\n", "\r")
    record = read_test_folder(write_test_folder(tmp_path, markers_text=markers, draws_text=DRAWS))
    assert record.marker_ids == ["A", "B", "C"] and record.marker_lines == [2, 3, 4]


def test_header_case_and_spaces_do_not_matter(tmp_path):
    markers = " Marker_ID , x0,Z0 ,STEP,Note\nA,1,50,1,kept\n"
    record = read_test_folder(write_test_folder(tmp_path, markers_text=markers, draws_text=DRAWS))
    assert record.marker_ids == ["A"] and record.marker_extra == [{"Note": "kept"}]


EXCEL_CASES = {
    # name: (overrides, file, line, field, words in the reason)
    "decimal comma in a comma file": ({"markers_text": HEADER + "A,1,50,\nB,-300,5,50,\n"}, M, 3, None, "write decimals with a point (1.816), or separate the columns with semicolons"),
    "quoted decimal comma in a comma file": ({"draws_text": 'step,mass\n1,"1,816"\n'}, D, 2, "mass", "write decimals with a point"),
    "two commas in a semicolon file": ({"draws_text": "step;mass\n1;1,816,5\n"}, D, 2, "mass", "'1,816,5' is not a number"),
    "step NA": ({"markers_text": HEADER + "A,1,50,NA\n"}, M, 2, "step", "leave the cell empty for a marker that was never drawn"),
    "step dash": ({"markers_text": HEADER + "A,1,50,1\nB,1,60,-\n"}, M, 3, "step", "leave the cell empty for a marker that was never drawn"),
    "step zero": ({"markers_text": HEADER + "A,1,50,0\n"}, M, 2, "step", "leave the cell empty for a marker that was never drawn"),
    "latin-1": ({"markers_text": (HEADER + "A\xe9,1,50,\n").encode("latin-1")}, M, 2, None, 'not UTF-8 or UTF-16 text (byte b\'\\xe9\' at offset 22); save it as "CSV UTF-8" (see docs/format.md)'),
    "utf-16 without bom": ({"markers_text": (HEADER + "A,1,50,\n").encode("utf-16-le")}, M, None, None, "UTF-16 text without a byte-order mark"),
    "semicolon header missing a column": ({"draws_text": "step;weight\n1;2\n"}, D, 1, "mass", "(step, weight; read as semicolon-separated)"),
    "unknown separator": ({"draws_text": "step|mass\n1|2\n"}, D, 1, "step", "('step|mass'; read as comma-separated); columns are step, mass (see docs/format.md)"),
}


@pytest.mark.parametrize("case", list(EXCEL_CASES), ids=list(EXCEL_CASES))
def test_excel_and_locale_mistakes_say_what_to_do(tmp_path, case):
    overrides, file, line, field, words = EXCEL_CASES[case]
    overrides = {"markers_text": HEADER + MARKER_ROWS, "draws_text": DRAWS, **overrides}
    err = read_error(write_test_folder(tmp_path, "folder", **overrides))
    assert (err.file, err.line, err.field) == (file, line, field), str(err)
    assert words in err.reason, err.reason
    assert "\n" not in str(err)


TOML_CASES = {
    # name: (test.toml's bytes from the default text, line, field, the reason)
    "latin-1": (lambda text: text.replace('"A. Tester"', '"Jos\xe9"').encode("latin-1"), 14, None,
                "is not UTF-8 or UTF-16 text (byte b'\\xe9' at offset 273); save it as UTF-8 text (a text editor's "
                "encoding UTF-8; see docs/format.md)"),
    "utf-16 without bom": (lambda text: text.encode("utf-16-le"), None, None,
                           "looks like UTF-16 text without a byte-order mark; save it as UTF-8 text (a text editor's "
                           "encoding UTF-8; see docs/format.md)"),
    "a typo of a key": (lambda text: text.replace("ore_width =", "ore_widht =").encode(), 3, "ore_widht",
                        "unknown key (did you mean 'ore_width'? see docs/format.md for the keys of test.toml)"),
    "a key of its own": (lambda text: text + 'colour = "red"\n', 16, "colour",
                         "unknown key (a typo? see docs/format.md for the keys of test.toml)"),
}


@pytest.mark.parametrize("case", list(TOML_CASES), ids=list(TOML_CASES))
def test_test_toml_mistakes_say_what_to_do_for_a_toml_file(tmp_path, case):
    from tests.labfiles import DEFAULT_META, render_toml

    change, line, field, reason = TOML_CASES[case]
    err = read_error(write_test_folder(tmp_path, "folder", toml_text=change(render_toml(DEFAULT_META))))
    assert (err.file, err.line, err.field, err.reason) == (T, line, field, reason), str(err)
    assert "CSV" not in str(err)


def test_docs_format_names_every_key_and_messages_point_at_it():
    from pipeline.labfiles import reader as labformat

    doc = (Path(__file__).parents[1] / labformat.FORMAT_DOC).read_text()
    for key in labformat.TEST_KEYS:
        assert f"`{key}`" in doc, key
    for unit in (*labformat.LENGTH_UNITS, *labformat.MASS_UNITS):
        assert f"`{unit}`" in doc, unit
    for column in (*labformat.MARKER_COLUMNS, *labformat.DRAW_COLUMNS):
        assert f"`{column}`" in doc, column
    source = Path(labformat.__file__).read_text()
    assert "FORMAT.md" not in source


def test_the_example_in_docs_format_reads(tmp_path):
    import re

    from pipeline.labfiles.plausibility import check_test
    from pipeline.labfiles.reader import FORMAT_DOC

    doc = (Path(__file__).parents[1] / FORMAT_DOC).read_text()
    example = doc.split("## A complete small example")[1]
    toml, markers, draws, excel = re.findall(r"```(?:toml)?\n(.*?)```", example, flags=re.S)[:4]
    folder = write_test_folder(tmp_path, toml_text=toml, markers_text=markers, draws_text=draws)
    record = read_test_folder(folder)
    assert record.marker_steps == [1, 2, 3, None] and check_test(record) == []
    (folder / "markers.csv").write_text(excel)
    assert read_test_folder(folder).x0_m.tolist() == [0.0]


def _locale_variants(text: str) -> dict[str, bytes]:
    """The same CSV as Excel saves it in other locales and encodings."""
    european = text.replace(",", ";").replace(".", ",")
    return {
        "utf-8 bom crlf": ("\ufeff" + text).replace("\n", "\r\n").encode(),
        "semicolons, decimal commas": european.encode(),
        "tabs, decimal commas, utf-16 le": european.replace(";", "\t").encode("utf-16"),
        "tabs, utf-16 be": b"\xfe\xff" + text.replace(",", "\t").encode("utf-16-be"),
        "upper-case header, cr": text.replace("marker_id,x0,z0,step", "MARKER_ID, X0 ,Z0,Step").replace("\n", "\r").encode(),
    }


@pytest.mark.parametrize("variant", list(_locale_variants("")), ids=str)
def test_locale_variants_read_as_the_plain_file(tmp_path, variant):
    plain = read_test_folder(write_test_folder(tmp_path / "plain"))
    files = {name: (plain.path / name).read_text() for name in ("markers.csv", "draws.csv")}
    folder = write_test_folder(
        tmp_path / "variant",
        markers_text=_locale_variants(files["markers.csv"])[variant],
        draws_text=_locale_variants(files["draws.csv"])[variant],
    )
    record = read_test_folder(folder)
    assert record.marker_ids == plain.marker_ids and record.marker_steps == plain.marker_steps
    np.testing.assert_array_equal(record.x0_m, plain.x0_m)
    np.testing.assert_array_equal(record.z0_m, plain.z0_m)
    np.testing.assert_array_equal(record.draw_mass_kg, plain.draw_mass_kg)


def test_the_wall_keys_are_read_in_metres_and_are_optional(tmp_path):
    walls = read_test_folder(write_test_folder(tmp_path, "W", length_unit="mm", footwall_x0=20.0,
                                               hanging_wall_x0=-225.0))
    assert walls.footwall_x0_m == 0.02 and walls.hanging_wall_x0_m == -0.225
    plain = read_test_folder(write_test_folder(tmp_path, "P"))
    assert plain.footwall_x0_m is None and plain.hanging_wall_x0_m is None
