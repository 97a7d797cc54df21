"""`drawlab export`: tidy tables with units in their names, in three formats, with a manifest."""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import math
import sqlite3

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from pipeline import __version__
from pipeline.db import display_url
from pipeline.export import (GRIDS_FILE, MANIFEST_FILE, TABLE_SQL, column_unit, export_all, export_command,
                             stack_grids)
from pipeline.simulate import table1_schemes
from tests.labfiles import analysed_database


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
def grids_dir(tmp_path_factory):
    """Two small grids on one lattice but over different ranges, with different point counts."""
    folder = tmp_path_factory.mktemp("grids")
    write_grid(folder / "a.nc", 55, "D55-W40", np.arange(-2, 2.01, 0.5), np.arange(0.5, 2.01, 0.5), [1.0, 2.0], 3, 1.4)
    write_grid(folder / "b.nc", 45, "D45-W40", np.arange(-1, 3.01, 0.5), np.arange(0.5, 3.01, 0.5), [1.0], 5, 1.3)
    return folder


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


def test_manifest_says_what_from_which_inputs_when_and_by_which_code(exports, url, db_path):
    paths = exports["csv"]
    manifest = json.loads((paths[0].parent / MANIFEST_FILE).read_text())
    assert manifest["drawlab_version"] == __version__
    assert manifest["database"] == display_url(url) and manifest["format"] == "csv"
    assert manifest["length_unit"] == "dm"
    created = dt.datetime.fromisoformat(manifest["created_at_utc"])
    assert abs((dt.datetime.now(dt.UTC) - created).total_seconds()) < 600
    tests = sql_rows(db_path, "SELECT test_id, content_sha256 FROM test_summary")
    assert sorted(manifest["inputs"]["tests"], key=lambda t: t["test_id"]) == sorted(tests, key=lambda t: t["test_id"])
    assert {g["file"].rsplit("/", 1)[-1] for g in manifest["inputs"]["grids"]} == {"a.nc", "b.nc"}
    codes = {r["code_version"] for r in sql_rows(db_path, "SELECT code_version FROM fit_result")}
    assert manifest["code_versions"] == sorted(codes)
    for entry in manifest["files"]:
        assert hashlib.sha256((paths[0].parent / entry["file"]).read_bytes()).hexdigest() == entry["sha256"]
    units = manifest["files"][0]["columns"]
    assert units["z_l_dm"] == "dm" and units["beta_dm_pow_2_minus_alpha"] == "dm^(2-alpha)"
    assert units["ore_width_m"] == "m" and units["alpha"] == "1" and units["method"] is None
    assert manifest["notes"] == ["stacked 2 grid files"]


def test_netcdf_and_parquet_carry_the_units_too(exports):
    nc = next(p for p in exports["netcdf"] if p.name == "fits_default.nc")
    with xr.open_dataset(nc) as ds:
        assert ds["z_l_dm"].attrs["units"] == "dm"
        assert ds["beta1_dm_pow_2_minus_alpha1"].attrs["units"] == "dm^(2-alpha1)"
        assert "units" not in ds["status"].attrs
    import pyarrow.parquet as pq

    meta = pq.read_schema(next(p for p in exports["parquet"] if p.name == "iez_points.parquet")).metadata
    assert json.loads(meta[b"drawlab_units"])["x_left_m"] == "m"


def test_grids_are_stacked_on_a_scheme_dimension(exports, grids_dir):
    path = next(p for p in exports["netcdf"] if p.name == GRIDS_FILE)
    with xr.open_dataset(path) as ds:
        assert list(ds.scheme.values) == ["D55-W40", "D45-W40"]  # file order a.nc, b.nc
        assert ds.sizes["z"] == 6 and ds.sizes["x"] == 11 and ds.sizes["height_of_draw"] == 2  # outer join
        assert ds.sizes["iez_point"] == 5  # no coordinate: padded at the end
        assert list(ds.alpha.values) == [1.4, 1.3] and list(ds.dip_deg.values) == [55.0, 45.0]
        assert ds.attrs["length_unit"] == "dm" and ds.attrs["ore_width_m"] == 0.4  # equal in both: global
        assert list(ds.source_file.values) == ["a.nc", "b.nc"]
        with xr.open_dataset(grids_dir / "a.nc") as a:
            mine = ds.sel(scheme="D55-W40").sel(x=a.x, z=a.z, height_of_draw=a.height_of_draw)
            assert np.array_equal(mine.log_discharge.values, a.log_discharge.values)
            assert np.array_equal(mine.zone.values, a.zone.values)
            assert np.array_equal(mine.inside.values, a.inside.values.astype(float))
        d55 = ds.sel(scheme="D55-W40")
        assert np.isnan(d55.log_discharge.sel(z=3.0)).all() and np.isnan(d55.inside.sel(x=3.0)).all()
        assert np.isnan(d55.exp_z.values[3:]).all() and list(d55.exp_z.values[:3]) == [0, 1, 2]
        assert np.isnan(ds.sel(scheme="D45-W40").inside.sel(height_of_draw=2.0)).all()


def test_grids_on_different_lattices_keep_their_own_coordinates(tmp_path):
    write_grid(tmp_path / "a.nc", 55, "D55-W40", np.linspace(-2, 2, 5), [0.5, 1.0], [1.0], 2, 1.4)
    write_grid(tmp_path / "b.nc", 45, "D45-W40", np.linspace(-2.03, 2.17, 7), [0.5, 1.0], [1.0], 2, 1.3)
    ds, files, note = stack_grids(tmp_path)
    assert note == "stacked 2 grid files" and ds.sizes["x_index"] == 7 and "x" not in ds.dims
    assert ds.x.dims == ("scheme", "x_index")
    assert np.isnan(ds.x.sel(scheme="D55-W40").values[5:]).all()
    assert np.array_equal(ds.x.sel(scheme="D45-W40").values, np.linspace(-2.03, 2.17, 7))


def test_no_grids_is_a_note_not_an_error_and_a_stale_stack_is_removed(url, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / GRIDS_FILE).write_bytes(b"old")
    paths = export_all(url, out, "csv", tmp_path / "no_such_grids")
    assert GRIDS_FILE not in [p.name for p in paths] and not (out / GRIDS_FILE).exists()
    manifest = json.loads((out / MANIFEST_FILE).read_text())
    missing = tmp_path / "no_such_grids"
    assert manifest["notes"] == [f"no theoretical grids in {missing} (*.nc): {GRIDS_FILE} not written"]
    assert manifest["inputs"]["grids"] == []


def test_grids_in_different_units_are_not_stacked(tmp_path):
    write_grid(tmp_path / "a.nc", 55, "D55-W40", [0.0, 1.0], [0.5], [1.0], 1, 1.4)
    ds = xr.open_dataset(tmp_path / "a.nc").load()
    ds.attrs["length_unit"] = "cm"
    ds.to_netcdf(tmp_path / "b.nc")
    stacked, files, note = stack_grids(tmp_path)
    assert stacked is None and len(files) == 2 and "different length units (cm, dm)" in note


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


def test_export_command_writes_under_out_export_and_reports(url, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("DRAWLAB_DB", url)
    assert export_command("csv", tmp_path, None) == 0
    out = capsys.readouterr().out
    assert f"wrote {tmp_path / 'export' / 'csv' / 'fits_default.csv'} (2 rows)" in out
    assert "note: no theoretical grids" in out and (tmp_path / "export" / "csv" / MANIFEST_FILE).exists()
    missing = tmp_path / "missing.db"
    assert export_command("csv", tmp_path, f"sqlite:///{missing}") == 2 and not missing.exists()
    assert "no database file" in capsys.readouterr().err


def test_fit_rows_in_the_export_match_all_fits(exports, db_path):
    fits_all = pd.read_csv(next(p for p in exports["csv"] if p.name == "fits_all.csv"))
    assert len(fits_all) == 2 * 2 * (1 + 2)  # schemes x methods x (pooled + repetitions)
    pooled = fits_all[fits_all["repetition"].isna()]
    assert len(pooled) == 4 and pooled["is_default"].sum() == 2
    assert all(math.isfinite(v) for v in fits_all["alpha"])
