"""`drawlab export`: tidy tables with units in their names, in three formats, with a manifest."""

from __future__ import annotations

import datetime as dt
import decimal
import hashlib
import importlib.metadata
import json
import math
import shutil
import sqlite3
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import xarray as xr
from xarray.testing import assert_identical

from pipeline import __version__
from pipeline.labfiles.simulated import simulate_batch
from pipeline.model.synthetic import table1_schemes
from pipeline.publish.catalog import recorded_decimals
from pipeline.publish.export import (
    GRIDS_FILE,
    GRIDS_LAYOUT,
    INT_FILL,
    MANIFEST_FILE,
    TABLE_SQL,
    VALUE_RULES,
    collect_grids,
    column_unit,
    export_all,
    export_command,
    read_grid,
)
from pipeline.store.db import display_url, make_engine, upgrade_to_head
from pipeline.store.grids import write_default_grids
from pipeline.store.ingest import ingest_paths
from tests.labfiles import analysed_database

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
SMALL_SCENE = {"x_count": 61, "z_count": 40}  # each scheme keeps its own x range


def quiet(_):
    pass


@pytest.fixture(scope="module")
def db_path(tmp_path_factory):
    """Two schemes (55/40 with z_demarcation, 45/40 without) x 2 repetitions, analysed."""
    return analysed_database(tmp_path_factory.mktemp("export"), [table1_schemes()[0], table1_schemes()[5]])


@pytest.fixture(scope="module")
def url(db_path):
    return f"sqlite:///{db_path}"


def sql_rows(db_path, sql):
    with sqlite3.connect(f"file:{db_path}?mode=ro", uri=True) as c:
        c.row_factory = sqlite3.Row
        return [dict(r) for r in c.execute(sql)]


def write_grid(path, dip, label, x, z, heights, n_points, alpha):
    rng = np.random.default_rng(len(x))
    ds = xr.Dataset(
        {"log_discharge": (("z", "x"), rng.normal(size=(len(z), len(x)))),
         "zone": (("z", "x"), np.where(np.asarray(z)[:, None] > 1.0, 2, 1).repeat(len(x), 1).astype("int8")),
         "inside": (("height_of_draw", "z", "x"), np.ones((len(heights), len(z), len(x)), bool)),
         "exp_z": (("iez_point",), np.arange(n_points, dtype=float))},
        coords={"z": ("z", z, {"units": "dm"}), "x": ("x", x, {"units": "dm"}),
                "height_of_draw": ("height_of_draw", heights, {"units": "dm"})},
        attrs={"Conventions": "CF-1.8", "dip_deg": float(dip), "length_unit": "dm", "alpha": alpha,
               "scheme": label, "ore_width_m": 0.4},
    )
    ds.to_netcdf(path)
    return ds


@pytest.fixture(scope="module")
def grids_dir(db_path, tmp_path_factory):
    """Both schemes' grids of a smaller scene (different x ranges), in that scene's own folder."""
    out = tmp_path_factory.mktemp("out")
    engine = make_engine(f"sqlite:///{db_path}")
    try:
        outcomes = write_default_grids(engine, out, echo=quiet, scene_overrides=SMALL_SCENE)
    finally:
        engine.dispose()
    assert [o.status for o in outcomes] == ["written", "written"]
    folders = {o.path.parent for o in outcomes}
    assert len(folders) == 1  # a scene's grids share its folder
    return folders.pop()


def read_back(path, fmt):
    if fmt == "csv":
        return pd.read_csv(path)
    if fmt == "parquet":
        return pd.read_parquet(path)
    with xr.open_dataset(path) as ds:
        return ds.to_dataframe().reset_index(drop=True)


@pytest.fixture(scope="module")
def exports(url, grids_dir, tmp_path_factory, db_path):
    before = (hashlib.sha256(db_path.read_bytes()).hexdigest(), db_path.stat().st_mtime_ns)
    out = {fmt: export_all(url, tmp_path_factory.mktemp(fmt), fmt, grids_dir) for fmt in ("csv", "parquet", "netcdf")}
    assert (hashlib.sha256(db_path.read_bytes()).hexdigest(), db_path.stat().st_mtime_ns) == before
    return out


VIEW_COUNTS = {"fits_default": "scheme_fit", "fits_all": "scheme_fit_all", "marker_discharge": "marker_discharge",
               "iez_points": "iez_point", "iez_agreement": "iez_agreement", "tests": "test_summary"}


@pytest.mark.parametrize("fmt", ["csv", "parquet", "netcdf"])
def test_every_table_round_trips_with_units_in_its_column_names(exports, fmt, db_path):
    paths = exports[fmt]
    names = [p.name for p in paths]
    suffix = {"csv": ".csv", "parquet": ".parquet", "netcdf": ".nc"}[fmt]
    assert names == [f"{t}{suffix}" for t in TABLE_SQL] + [GRIDS_FILE, MANIFEST_FILE]
    manifest = json.loads(paths[-1].read_text())
    rows = {e["file"]: e["rows"] for e in manifest["files"]}
    for table, view in VIEW_COUNTS.items():
        df = read_back(paths[names.index(f"{table}{suffix}")], fmt)
        n = sql_rows(db_path, f"SELECT COUNT(*) AS n FROM {view}")[0]["n"]
        assert len(df) == n == rows[f"{table}{suffix}"] and n > 0, table
        assert "scheme" in df.columns and set(df["scheme"]) == {"D55-W40", "D45-W40"}, table
    fits = read_back(paths[0], fmt)
    for column in ("dip_deg", "ore_width_m", "z_l_dm", "z_l_ci_low_dm", "beta_dm_pow_2_minus_alpha",
                   "beta_ci_high_dm_pow_2_minus_alpha", "beta1_se_dm_pow_2_minus_alpha1", "alpha", "f", "r_a",
                   "fit_time_s", "fit_length_unit", "created_at_utc"):
        assert column in fits.columns, column
    assert not {"z_l", "beta", "beta1", "length_unit", "seconds"} & set(fits.columns)
    stored = {(r["dip_deg"], r["ore_width_m"]): r for r in sql_rows(db_path, "SELECT * FROM scheme_fit")}
    for _, row in fits.iterrows():
        ref = stored[(row["dip_deg"], row["ore_width_m"])]
        assert row["beta_dm_pow_2_minus_alpha"] == pytest.approx(ref["beta"], rel=1e-12)
        assert row["z_l_dm"] == pytest.approx(ref["z_l"], rel=1e-12)
        assert row["alpha_ci_low"] == pytest.approx(ref["alpha_ci_low"], rel=1e-12)
    markers = read_back(paths[names.index(f"marker_discharge{suffix}")], fmt)
    assert {"test_id", "repetition", "x0_m", "z0_m", "q_lo_m2", "q_hi_m2", "mass_lo_kg", "dip_deg"} <= set(markers)
    points = read_back(paths[names.index(f"iez_points{suffix}")], fmt)
    assert {"height_m", "z_m", "x_left_m", "x_right_m", "q_f_m2", "source"} <= set(points)


def test_manifest_says_what_from_which_inputs_when_and_by_which_code(exports, url, db_path, grids_dir):
    paths = exports["csv"]
    manifest = json.loads((paths[0].parent / MANIFEST_FILE).read_text())
    assert manifest["drawlab_version"] == __version__
    assert manifest["database"] == display_url(url) and manifest["format"] == "csv"
    assert manifest["length_unit"] == "dm"
    created = dt.datetime.fromisoformat(manifest["created_at_utc"])
    assert abs((dt.datetime.now(dt.UTC) - created).total_seconds()) < 600
    tests = sql_rows(db_path, "SELECT test_id, content_sha256 FROM test_summary")
    assert sorted(manifest["inputs"]["tests"], key=lambda t: t["test_id"]) == sorted(tests, key=lambda t: t["test_id"])
    read = {g["file"].rsplit("/", 1)[-1] for g in manifest["inputs"]["grids"]}
    assert read == {p.name for p in grids_dir.glob("*.nc")}
    codes = {r["code_version"] for r in sql_rows(db_path, "SELECT code_version FROM fit_result")}
    assert manifest["code_versions"] == sorted(codes)
    for entry in manifest["files"]:
        assert hashlib.sha256((paths[0].parent / entry["file"]).read_bytes()).hexdigest() == entry["sha256"]
    units = manifest["files"][0]["columns"]
    assert units["z_l_dm"] == "dm" and units["beta_dm_pow_2_minus_alpha"] == "dm^(2-alpha)"
    assert units["ore_width_m"] == "m" and units["alpha"] == "1" and units["method"] is None
    assert manifest["notes"] == ["collected 2 grid files"] and manifest["values"] == VALUE_RULES


def test_netcdf_and_parquet_carry_the_units_too(exports):
    nc = next(p for p in exports["netcdf"] if p.name == "fits_default.nc")
    with xr.open_dataset(nc) as ds:
        assert ds["z_l_dm"].attrs["units"] == "dm"
        assert ds["beta1_dm_pow_2_minus_alpha1"].attrs["units"] == "dm^(2-alpha1)"
        assert "units" not in ds["status"].attrs
    import pyarrow.parquet as pq

    meta = pq.read_schema(next(p for p in exports["parquet"] if p.name == "iez_points.parquet")).metadata
    assert json.loads(meta[b"drawlab_units"])["x_left_m"] == "m"


def grid_files(grids_dir):
    return sorted(grids_dir.glob("*.nc"))


def test_every_scheme_reads_back_identical_to_its_own_grid_file(exports, grids_dir):
    path = next(p for p in exports["netcdf"] if p.name == GRIDS_FILE)
    files = grid_files(grids_dir)
    originals = []
    for file in files:
        with xr.open_dataset(file) as ds:
            originals.append(ds.load())
    assert not np.array_equal(originals[0].x.values, originals[1].x.values)  # what the old stack mangled
    for original in originals:
        label = original.attrs["scheme"]
        mine = read_grid(path, label)
        assert_identical(mine, original)  # data, coordinates, attributes
        assert {n: v.dtype for n, v in mine.variables.items()} == {n: v.dtype for n, v in original.variables.items()}
        assert mine.zone.dtype == np.int8
        with xr.open_dataset(path, group=label) as plain:  # what a user types
            assert_identical(plain.load(), original)
    tree = xr.open_datatree(path)
    root = tree.to_dataset()
    assert list(root.label.values) == [o.attrs["scheme"] for o in originals] == sorted(tree.children)
    assert list(root.source_file.values) == [f.name for f in files]
    assert list(root.dip_deg.values) == [o.attrs["dip_deg"] for o in originals]
    assert list(root.length_unit.values) == ["dm", "dm"] and root.attrs["comment"] == GRIDS_LAYOUT


def compliance(path: Path) -> dict:
    """compliance-checker's CF 1.8 complaints by priority (as tests/test_grids.py runs it).

    Its group check looks up a dimension called "time" in every group and raises where
    there is none; that exception is the checker's, so it alone is let through.
    """
    result = subprocess.run([str(BIN / "compliance-checker"), "--test", "cf:1.8", "-c", "lenient", "-f", "json",
                             "-o", "-", str(path)], capture_output=True, text=True, timeout=120)
    exceptions = [line for line in (result.stdout + result.stderr).splitlines() if line.startswith("cf:1.8.check_")]
    assert exceptions in ([], ["cf:1.8.check_invalid_same_named_dimension_across_groups: 'time'"]), result.stdout
    assert result.returncode == (2 if exceptions else 0), result.stdout + result.stderr
    report = json.loads(result.stdout[result.stdout.index("{"):])["cf:1.8"]
    return {level: {c["name"] for c in report[f"{level}_priorities"] if c["msgs"]}
            for level in ("high", "medium", "low")}


def test_the_grids_export_and_each_of_its_groups_are_cf_clean(exports, tmp_path):
    path = next(p for p in exports["netcdf"] if p.name == GRIDS_FILE)
    assert compliance(path) == {"high": set(), "medium": set(), "low": set()}
    for label in xr.open_datatree(path).children:
        alone = tmp_path / f"{label}.nc"
        read_grid(path, label).to_netcdf(alone)  # the group as a file of its own
        issues = compliance(alone)
        # the grid files' one accepted complaint (tests/test_grids.py): axis="X" taken for a longitude
        assert issues["high"] == set() and issues["medium"] <= {"§4.2 Longitude Coordinate"}
        assert issues["low"] == set()


def test_grids_in_different_units_keep_their_own_and_one_label_twice_names_groups_by_file(tmp_path):
    write_grid(tmp_path / "a.nc", 55, "D55-W40", [0.0, 1.0], [0.5], [1.0], 1, 1.4)
    ds = xr.open_dataset(tmp_path / "a.nc").load()
    ds.attrs["length_unit"] = "cm"
    ds.to_netcdf(tmp_path / "b.nc")
    index, groups, files, note = collect_grids(tmp_path)
    assert note == "collected 2 grid files" and list(groups) == ["a", "b"] and len(files) == 2
    assert list(index.length_unit.values) == ["dm", "cm"] and list(index.label.values) == ["a", "b"]
    assert groups["b"].attrs["length_unit"] == "cm"


def test_no_grids_is_a_note_not_an_error_and_a_stale_grids_file_is_removed(url, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / GRIDS_FILE).write_bytes(b"old")
    paths = export_all(url, out, "csv", tmp_path / "no_such_grids")
    assert GRIDS_FILE not in [p.name for p in paths] and not (out / GRIDS_FILE).exists()
    manifest = json.loads((out / MANIFEST_FILE).read_text())
    missing = tmp_path / "no_such_grids"
    assert manifest["notes"] == [f"no theoretical grids in {missing} (*.nc): {GRIDS_FILE} not written"]
    assert manifest["inputs"]["grids"] == []


def test_parameters_can_be_exported_in_another_length_unit(url, tmp_path, db_path):
    paths = export_all(url, tmp_path, "csv", None, length_unit="cm")
    fits = pd.read_csv(paths[0])
    stored = {(r["dip_deg"], r["ore_width_m"]): r for r in sql_rows(db_path, "SELECT * FROM scheme_fit")}
    for _, row in fits.iterrows():
        ref = stored[(row["dip_deg"], row["ore_width_m"])]
        assert row["z_l_cm"] == pytest.approx(10 * ref["z_l"])
        assert row["beta_cm_pow_2_minus_alpha"] == pytest.approx(ref["beta"] * 10 ** (2 - ref["alpha"]))
        assert row["beta1_ci_low_cm_pow_2_minus_alpha1"] == pytest.approx(
            ref["beta1_ci_low"] * 10 ** (2 - ref["alpha1"]))
        assert row["fit_length_unit"] == "dm" and row["alpha"] == pytest.approx(ref["alpha"])
    assert json.loads((tmp_path / MANIFEST_FILE).read_text())["length_unit"] == "cm"


def test_column_units():
    assert column_unit("x0_m") == "m" and column_unit("q_lo_m2") == "m2" and column_unit("mass_hi_kg") == "kg"
    assert column_unit("z_l_mm") == "mm" and column_unit("beta_se_m_pow_2_minus_alpha") == "m^(2-alpha)"
    assert column_unit("n_tests") == "1" and column_unit("status", numeric=False) is None
    assert column_unit("dip_deg") == "degree" and column_unit("fit_time_s") == "s"


def test_export_command_writes_under_out_export_and_reports(url, grids_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("DRAWLAB_DB", url)
    shutil.copytree(grids_dir, tmp_path / "grids")
    assert export_command("csv", tmp_path, None) == 0
    out = capsys.readouterr().out
    assert f"wrote {tmp_path / 'export' / 'csv' / 'fits_default.csv'} (2 rows)" in out
    assert f"wrote {tmp_path / 'export' / 'csv' / GRIDS_FILE}" in out and "note: collected 2 grid files" in out
    assert (tmp_path / "export" / "csv" / MANIFEST_FILE).exists()
    missing = tmp_path / "missing.db"
    assert export_command("csv", tmp_path, f"sqlite:///{missing}") == 2 and not missing.exists()
    assert "no database file" in capsys.readouterr().err


def test_export_elsewhere_reads_the_grids_where_the_run_wrote_them_or_refuses(db_path, tmp_path, capsys):
    from sqlalchemy.orm import Session

    from pipeline.store.runlog import start_run

    db = Path(shutil.copy(db_path, tmp_path / "lab.db"))
    url = f"sqlite:///{db}"
    elsewhere = tmp_path / "share"
    assert export_command("csv", elsewhere, url) == 1  # fitted schemes, and no grid anywhere: refused
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: no theoretical grids in {elsewhere / 'grids'}: "), err
    assert "2 fitted schemes, so nothing was exported" in err[0] and not elsewhere.exists()

    run_out = tmp_path / "out"  # a run's output folder, recorded with its run as drawlab run records it
    engine = make_engine(url)
    try:
        with Session(engine) as session, session.begin():
            run_id = start_run(session, "test-code", str(run_out))
        assert [o.status for o in write_default_grids(engine, run_out, echo=quiet)] == ["written", "written"]
    finally:
        engine.dispose()
    assert export_command("netcdf", elsewhere, url) == 0
    out = capsys.readouterr().out
    assert f"note: grids read from {run_out / 'grids'}, where run {run_id} wrote them" in out
    exported = elsewhere / "export" / "netcdf" / GRIDS_FILE
    manifest = json.loads((exported.parent / MANIFEST_FILE).read_text())
    assert {Path(g["file"]).parent for g in manifest["inputs"]["grids"]} == {run_out / "grids"}
    for path in sorted((run_out / "grids").glob("*.nc")):
        with xr.open_dataset(path) as own:
            assert_identical(read_grid(exported, own.attrs["scheme"]), own.load())


def test_fit_rows_in_the_export_match_all_fits(exports, db_path):
    fits_all = pd.read_csv(next(p for p in exports["csv"] if p.name == "fits_all.csv"))
    assert len(fits_all) == 2 * 3 * (1 + 2)  # schemes x methods x (pooled + repetitions)
    pooled = fits_all[fits_all["repetition"].isna()]
    assert len(pooled) == 6 and pooled["is_default"].sum() == 2
    assert all(math.isfinite(v) for v in fits_all["alpha"])


def test_repetition_is_an_integer_in_both_fits_files_with_the_pooled_fit_as_its_fill(exports):
    """fits_default holds only pooled fits (no repetition at all), fits_all both kinds: one type."""
    import pyarrow.parquet as pq

    for name in ("fits_default", "fits_all"):
        path = next(p for p in exports["netcdf"] if p.name == f"{name}.nc")
        with xr.open_dataset(path, mask_and_scale=False) as ds:
            repetition, pooled = ds["repetition"], ds["test_id"].values == ""
            assert repetition.dtype == np.int64 and repetition.attrs["_FillValue"] == INT_FILL, name
            assert "marks a pooled fit" in repetition.attrs["comment"] and repetition.attrs["units"] == "1"
            assert pooled.any() and (repetition.values[pooled] == INT_FILL).all()
            assert (repetition.values[~pooled] >= 1).all()
        schema = pq.read_schema(next(p for p in exports["parquet"] if p.name == f"{name}.parquet"))
        assert str(schema.field("repetition").type) == "int64", name


FOR_THE_UNIT = {"length_unit", "z_l", "z_l_low", "z_l_high"} | {
    f"{beta}{stat}" for beta in ("beta", "beta1") for stat in ("", "_se", "_ci_low", "_ci_high")}


def test_a_column_has_one_name_in_the_views_and_the_exports(exports, db_path):
    """Only the parameters whose unit is the export's get another name there (z_l -> z_l_dm)."""
    paths = {p.name: p for p in exports["csv"]}
    for table, view in VIEW_COUNTS.items():
        in_view = set(sql_rows(db_path, f"SELECT * FROM {view} LIMIT 1")[0])
        exported = set(pd.read_csv(paths[f"{table}.csv"], nrows=1).columns)
        renamed = FOR_THE_UNIT if table.startswith("fits") else set()
        assert in_view - exported == renamed & in_view, table
    assert {"fit_time_s", "created_at_utc"} <= set(sql_rows(db_path, "SELECT * FROM scheme_fit_all LIMIT 1")[0])
    assert "ingested_at_utc" in sql_rows(db_path, "SELECT * FROM test_summary LIMIT 1")[0]


# --- values as recorded (sample data) and the formats' requirements -------------------

SAMPLE = ROOT / "sample_data"
SAMPLE_TESTS = ("D55-W40-R1", "D55-W40-R2", "D45-W40-R1")


@pytest.fixture(scope="module")
def sample_csv(tmp_path_factory):
    """Some of the bundled sample tests, ingested only (no fits), exported as CSV."""
    folder = tmp_path_factory.mktemp("sample")
    url = f"sqlite:///{folder / 'drawlab.db'}"
    engine = make_engine(url)
    try:
        upgrade_to_head(engine)
        ingest_paths(engine, [SAMPLE / name for name in SAMPLE_TESTS], echo=quiet, echo_err=quiet)
    finally:
        engine.dispose()
    export_all(url, folder / "csv", "csv", None)
    return folder / "csv"


def recorded_masses(test_id):
    """The step masses of draws.csv as written (kg), and their running sums in exact decimals."""
    lines = (SAMPLE / test_id / "draws.csv").read_text().splitlines()[1:]
    masses = [decimal.Decimal(line.split(",")[1]) for line in lines]
    sums, total = [], decimal.Decimal(0)
    for m in masses:
        total += m
        sums.append(total)
    return masses, sums


def csv_text_rows(path):
    import csv

    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_csv_writes_integers_as_integers_and_null_steps_empty(sample_csv):
    rows = csv_text_rows(sample_csv / "marker_discharge.csv")
    steps = [r["step"] for r in rows]
    assert "" in steps and all(s == "" or s.isdigit() for s in steps)  # 40, never 40.0
    assert {r["drawn"] for r in rows} == {"0", "1"}
    tests = csv_text_rows(sample_csv / "tests.csv")
    assert all(r[c].isdigit() for r in tests for c in ("repetition", "n_markers", "n_drawn", "n_steps"))
    assert pd.read_csv(sample_csv / "marker_discharge.csv")["step"].dropna().map(float.is_integer).all()


def test_csv_writes_masses_as_recorded(sample_csv):
    rows = csv_text_rows(sample_csv / "marker_discharge.csv")
    tests = {r["test_id"]: r for r in csv_text_rows(sample_csv / "tests.csv")}
    assert set(tests) == set(SAMPLE_TESTS)
    for test_id in SAMPLE_TESTS:
        masses, sums = recorded_masses(test_id)
        places = max(-m.as_tuple().exponent for m in masses)
        exact = {decimal.Decimal(0)} | set(sums)
        mine = [r for r in rows if r["test_id"] == test_id]
        written = [r[c] for r in mine for c in ("mass_lo_kg", "mass_hi_kg") if r[c]]
        assert all(len(w.split(".")[1]) <= places for w in written), test_id  # no 78.80599999999998
        assert {decimal.Decimal(w) for w in written} <= exact, test_id  # the recorded sums, digit for digit
        assert decimal.Decimal(tests[test_id]["total_mass_kg"]) == sums[-1]
        by_step = {int(r["step"]): decimal.Decimal(r["mass_hi_kg"]) for r in mine if r["step"]}
        assert all(by_step[step] == sums[step - 1] for step in by_step)
    manifest = json.loads((sample_csv / MANIFEST_FILE).read_text())
    assert "decimals of the test's recorded step masses" in manifest["values"]["masses"]


def test_recorded_decimals():
    assert recorded_decimals(np.array([1.816, 2.0, 2.035])) == 3
    assert recorded_decimals(np.array([1234.5 / 1000])) == 4  # grams in kg: 1.2345
    assert recorded_decimals(np.array([0.1 + 0.2])) == 1  # float noise is not a decimal
    assert recorded_decimals(np.array([1 / 3])) == 9 and recorded_decimals(np.array([np.nan, 2.0])) == 0


def test_parquet_without_pyarrow_writes_nothing_and_says_what_to_install(url, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # as on a machine without it
    out = tmp_path / "out"
    assert export_command("parquet", out, url) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pyarrow" in err and "pip install pyarrow" in err
    assert not out.exists()


def test_an_unknown_format_writes_nothing(url, tmp_path, capsys):
    assert export_command("xlsx", tmp_path / "out", url) == 2
    assert "unknown format 'xlsx'" in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_pyarrow_is_a_default_dependency():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert any(d.startswith("pyarrow") for d in project["dependencies"])
    installed = importlib.metadata.requires("drawlab")  # what `pip install -e .` recorded
    assert any(r.startswith("pyarrow") and "extra" not in r for r in installed)


def test_integers_and_masses_as_recorded_on_both_backends(engine, db_url, tmp_path):
    """SQLite and PostgreSQL give the same CSV: steps as integers or empty, masses with one decimal."""
    from tests.labfiles import write_test_folder

    masses = (0.1, 0.1, 0.1, 0.1, 0.2, 0.1)  # running sums 0.30000000000000004, 0.6000000000000001, ...
    write_test_folder(tmp_path / "in", draws=list(enumerate(masses, start=1)))
    ingest_paths(engine, [tmp_path / "in"], echo=quiet, echo_err=quiet)
    export_all(db_url, tmp_path / "csv", "csv", None)
    rows = csv_text_rows(tmp_path / "csv" / "marker_discharge.csv")
    assert [r["step"] for r in rows if r["marker_id"] in ("L01-M01", "L01-M02", "L01-M03")] == ["1", "2", ""]
    assert {r["step"] for r in rows if r["step"]} == {"1", "2", "4", "5"}
    assert {r["mass_lo_kg"] for r in rows if r["step"]} == {"0.0", "0.1", "0.3", "0.4"}
    assert {r["mass_hi_kg"] for r in rows if r["step"]} == {"0.1", "0.2", "0.4", "0.6"}
    assert {r["mass_lo_kg"] for r in rows if not r["step"]} == {"0.7"}
    assert csv_text_rows(tmp_path / "csv" / "tests.csv")[0]["total_mass_kg"] == "0.7"


@pytest.mark.parametrize("fmt", ["csv", "netcdf"])
def test_an_analysed_database_exports_every_view_whole_on_both_backends(engine, db_url, tmp_path, fmt):
    """Ingest, analysis and export end to end: each file holds its view's rows, the fits its numbers."""
    from sqlalchemy import text

    from pipeline.store.analysis import analyse_database

    simulate_batch(tmp_path / "batch", [table1_schemes()[4]], repetitions=2, seed=3)
    ingest_paths(engine, [tmp_path / "batch"], echo=quiet, echo_err=quiet)
    analyse_database(engine, echo=quiet)
    paths = export_all(db_url, tmp_path / fmt, fmt, None)
    suffix = {"csv": ".csv", "netcdf": ".nc"}[fmt]
    by_name = {p.name: p for p in paths}
    with engine.connect() as c:
        for table, view in VIEW_COUNTS.items():
            n = c.execute(text(f"SELECT COUNT(*) FROM {view}")).scalar_one()
            assert len(read_back(by_name[f"{table}{suffix}"], fmt)) == n and n > 0, table
        stored = c.execute(text("SELECT beta, z_l, alpha_ci_low FROM scheme_fit")).one()
    fits = read_back(by_name[f"fits_default{suffix}"], fmt)
    assert fits["beta_dm_pow_2_minus_alpha"].tolist() == pytest.approx([stored.beta], rel=1e-12)
    assert fits["z_l_dm"].tolist() == pytest.approx([stored.z_l], rel=1e-12)
    assert fits["alpha_ci_low"].tolist() == pytest.approx([stored.alpha_ci_low], rel=1e-12)
