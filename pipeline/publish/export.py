"""``drawlab export``: the results as tidy tables (CSV, Parquet or netCDF) plus a manifest.

Every column name ends in its unit: ``_m`` metres, ``_m2`` square metres (a discharged
area per unit model thickness), ``_kg``, ``_deg`` degrees, ``_s`` seconds, ``_utc`` a UTC
time stamp. A name without a unit suffix is a pure number, a count, a flag or text
(``alpha``, ``alpha1``, ``f``, ``r_a``, ``r_b``, ``sigma`` = scatter of ln discharge,
``overlap`` = intersection over union of the IEZ areas).

Fitted parameters are exported in one length unit U (``length_unit``; by default the unit
most fits were made in, normally dm), named in the column: ``z_l_dm``, and for the flow
parameters whose unit depends on an exponent ``beta_dm_pow_2_minus_alpha`` (beta in
dm^(2-alpha)) and ``beta1_dm_pow_2_minus_alpha1``. A fit stored in another unit is
converted like ``TwoZoneParams.scaled`` (its standard errors and interval bounds scale with
the same factor; the uncertainty of alpha in that factor is ignored). ``fit_length_unit``
keeps the unit the fit was made in.

Files (one per table, named after it): ``fits_default`` (view scheme_fit), ``fits_all``
(scheme_fit_all), ``marker_discharge``, ``iez_points``, ``iez_agreement``, ``tests``; and
``theoretical_grids.nc`` (``GRIDS_LAYOUT``): every grid of ``grids_dir/*.nc`` as a netCDF
group named after its scheme, exactly as in its own file. ``drawlab export --out DIR`` reads
them from ``DIR/grids``, else from the grids folder of the newest run that recorded one
(``pipeline_run.out_dir``, ``locate_grids``); with fitted schemes and no grids in either
it refuses (exit 1, nothing written), since the export could not include them; without
fits there is nothing to grid and the file is left out with a note. Every table has the
scheme's label in its ``scheme`` column.
``manifest.json`` lists the files with row counts, sha256 and the unit of every column,
the tests' content hashes, the grid files read, the drawlab version, the (password-free)
database URL, the time, the grids file's layout (its entry's ``layout``) and the rules
below (``values``).

Values as recorded (``VALUE_RULES``): integer columns stay integers (a NULL is an empty
CSV cell, a nullable integer in Parquet, the ``_FillValue`` in netCDF: the pooled fits'
``repetition`` in both fits files, said in its ``comment``); masses in kg, which the
database holds as running sums of the step masses, are rounded to the decimals of the
test's recorded step masses, so a CSV shows ``78.806`` where the sum was
``78.80599999999998``.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import importlib.util
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr
from sqlalchemy import Engine

from models import scheme_label
from pipeline import __version__
from pipeline.core.tempfiles import replacing
from pipeline.core.units import LENGTH_UNITS_M
from pipeline.grids.compute import CONVENTIONS
from pipeline.publish.catalog import MASS_DECIMALS_MAX, recorded_decimals
from pipeline.store.db import display_url, resolve_url
from pipeline.store.netcdf import NETCDF_LOCK

FORMATS = {"csv": ".csv", "parquet": ".parquet", "netcdf": ".nc"}
#: Python modules a format needs, checked before anything is written.
FORMAT_MODULES = {"csv": (), "parquet": ("pyarrow",), "netcdf": ("netCDF4",)}
GRIDS_LAYOUT = (
    "one netCDF group per scheme, named by its label (e.g. D55-W40), holding that scheme's grid file "
    "unchanged: its dimensions, coordinates, variables with their dtypes (zone int8), attributes and fill "
    "values; read one with xarray.open_dataset(path, group='D55-W40') or all with xarray.open_datatree(path). "
    "The root group lists them on dimension scheme: label (the group's name), source_file, length_unit, dip_deg, "
    "ore_width_m.")
INT_FILL = np.int64(-2147483647)  # netCDF's default int fill: NULL in an integer column
#: Columns that are integers in the database: integers in every file even when all NULL (the
#: pooled fits of fits_default have no repetition), not text.
INTEGER_COLUMNS = frozenset({"repetition", "step", "drawn", "n_tests", "n_markers", "n_drawn", "n_steps",
                             "n_warnings", "n_levels"})
#: What an integer column's NULL means, said in its netCDF ``comment`` (CF: the _FillValue).
FILL_MEANINGS = {"repetition": "the _FillValue marks a pooled fit (over every repetition of the scheme), "
                               "which has no repetition"}
VALUE_RULES = {
    "integers": "integer columns are written as integers (repetition too, also where every row is a pooled "
                "fit); NULL is an empty CSV cell, a null in Parquet (nullable int64) and the variable's "
                f"_FillValue ({int(INT_FILL)}) in netCDF, which xarray decodes to NaN in floats unless opened "
                "with mask_and_scale=False",
    "masses": "columns ending in _kg are rounded to the decimals of the test's recorded step masses "
              f"(at most {MASS_DECIMALS_MAX} decimals): the database keeps cumulative masses as running sums, "
              "whose binary float noise the rounding removes",
    "other_floats": "written as the shortest decimal that reads back to the same float",
}
FLAG_COLUMNS = frozenset({"stale", "is_default"})
GRIDS_FILE = "theoretical_grids.nc"
MANIFEST_FILE = "manifest.json"

TABLE_SQL = {
    "fits_default": "SELECT * FROM scheme_fit ORDER BY dip_deg DESC, ore_width_m DESC",
    "fits_all": "SELECT * FROM scheme_fit_all ORDER BY dip_deg DESC, ore_width_m DESC, method, repetition",
    "marker_discharge": (
        "SELECT ts.dip_deg, ts.ore_width_m, md.scheme, ts.repetition, md.test_id, md.marker_id, md.x0_m, md.z0_m, "
        "md.step, md.drawn, md.mass_lo_kg, md.mass_hi_kg, md.q_lo_m2, md.q_hi_m2 FROM marker_discharge md "
        "JOIN test_summary ts ON ts.test_id = md.test_id ORDER BY md.test_id, md.z0_m, md.x0_m"),
    "iez_points": ("SELECT * FROM iez_point ORDER BY dip_deg DESC, ore_width_m DESC, source, method, test_id, "
                   "height_m, z_m"),
    "iez_agreement": "SELECT * FROM iez_agreement ORDER BY dip_deg DESC, ore_width_m DESC, method, height_m",
    "tests": "SELECT * FROM test_summary ORDER BY dip_deg DESC, ore_width_m DESC, repetition, test_id",
}
_STATS = ("", "_se", "_ci_low", "_ci_high")
_SUFFIX_UNITS = {"_m2": "m2", "_m": "m", "_kg": "kg", "_deg": "degree", "_s": "s"}


# --- reading ------------------------------------------------------------------------

def read_table(engine: Engine, sql: str) -> pd.DataFrame:
    """Rows of ``sql`` as a DataFrame (a read-only transaction, rolled back).

    A column whose values are all integers (or NULL), and an ``INTEGER_COLUMNS`` column even
    when every value is NULL, becomes a nullable ``Int64`` column, so a NULL step does not
    turn the others into floats nor an all-NULL repetition into text.
    """
    from pipeline.store.readonly import read_only_rows

    columns, rows = read_only_rows(engine, sql)
    df = pd.DataFrame.from_records(rows, columns=columns)
    for i, name in enumerate(columns):
        values = [row[i] for row in rows if row[i] is not None]
        if (values or name in INTEGER_COLUMNS) and all(isinstance(v, int) and not isinstance(v, bool)
                                                       for v in values):
            df[name] = pd.array([row[i] for row in rows], dtype="Int64")
    return df


def mass_decimals(engine: Engine) -> dict[str, int]:
    """Every test's decimals of its recorded step masses in kg (``recorded_decimals``)."""
    steps = read_table(engine, "SELECT t.test_id, d.mass_kg FROM draw_step d JOIN test t ON t.id = d.test_pk")
    if steps.empty:
        return {}
    return {test_id: recorded_decimals(group["mass_kg"].to_numpy(float))
            for test_id, group in steps.groupby("test_id")}


def round_masses(df: pd.DataFrame, decimals: dict[str, int]) -> pd.DataFrame:
    """Every ``*_kg`` column rounded, row by row, to its test's recorded decimals."""
    if "test_id" not in df or df.empty:
        return df
    places = df["test_id"].map(decimals)
    out = df.copy()
    for name in [c for c in df.columns if c.endswith("_kg")]:
        out[name] = [v if v is None or d != d or v != v else round(float(v), int(d))
                     for v, d in zip(df[name], places)]
        out[name] = out[name].astype(float)
    return out


def export_length_unit(fits: pd.DataFrame) -> str:
    """The unit most fits were made in (dm when there are none)."""
    units = Counter(fits["length_unit"].dropna()) if "length_unit" in fits else Counter()
    return units.most_common(1)[0][0] if units else "dm"


def tidy_fits(fits: pd.DataFrame, unit: str) -> pd.DataFrame:
    """Fit rows with every length-bearing parameter in ``unit`` and the unit in its name."""
    df = fits.copy()
    if df.empty:
        df["length_unit"] = pd.Series(dtype=object)
    factor = df["length_unit"].map(lambda u: LENGTH_UNITS_M.get(u, np.nan) / LENGTH_UNITS_M[unit]).astype(float)
    renames = {"length_unit": "fit_length_unit", "seconds": "fit_time_s", "created_at": "created_at_utc",  # pre-0013
               "z_l": f"z_l_{unit}", "z_l_low": f"z_l_ci_low_{unit}", "z_l_high": f"z_l_ci_high_{unit}"}
    for column in ("z_l", "z_l_low", "z_l_high"):
        df[column] = df[column].astype(float) * factor
    for beta, alpha in (("beta", "alpha"), ("beta1", "alpha1")):
        scale = factor ** (2.0 - df[alpha].astype(float))
        for stat in _STATS:
            df[beta + stat] = df[beta + stat].astype(float) * scale
            renames[beta + stat] = f"{beta}{stat}_{unit}_pow_2_minus_{alpha}"
    return df.rename(columns=renames)


def read_tables(engine: Engine, unit: str | None = None) -> tuple[dict[str, pd.DataFrame], str]:
    """Every export table (tidy), and the length unit the fits are given in."""
    tables = {name: read_table(engine, sql) for name, sql in TABLE_SQL.items()}
    unit = unit or export_length_unit(tables["fits_all"])
    if unit not in LENGTH_UNITS_M:
        raise ValueError(f"unknown length unit {unit!r}; known: {', '.join(LENGTH_UNITS_M)}")
    for name in ("fits_default", "fits_all"):
        tables[name] = tidy_fits(tables[name], unit)
    tables["tests"] = tables["tests"].rename(columns={"ingested_at": "ingested_at_utc"})  # a view before 0013
    decimals = mass_decimals(engine)
    for name, df in tables.items():
        for flag in FLAG_COLUMNS.intersection(df.columns):  # SQLite gives 0/1, PostgreSQL booleans
            df[flag] = df[flag].astype(bool)
        tables[name] = round_masses(df, decimals)
    return tables, unit


# --- units --------------------------------------------------------------------------

def column_unit(name: str, numeric: bool = True) -> str | None:
    """The unit a column name states: "1" for a pure number or count, None for text and flags."""
    if not numeric:
        return None
    if "_pow_2_minus_" in name:  # e.g. beta_se_dm_pow_2_minus_alpha
        head, exponent = name.split("_pow_2_minus_", 1)
        return f"{head.rsplit('_', 1)[1]}^(2-{exponent})"
    for suffix, unit in _SUFFIX_UNITS.items():
        if name.endswith(suffix):
            return unit
    for unit in LENGTH_UNITS_M:
        if name.startswith("z_l") and name.endswith(f"_{unit}"):
            return unit
    return "1"


# --- writing ------------------------------------------------------------------------

def _for_netcdf(df: pd.DataFrame) -> xr.Dataset:
    """A table as a dataset on dimension ``row``; text NULLs become "" and times ISO text."""
    data = {}
    for name in df.columns:
        values = df[name]
        if pd.api.types.is_datetime64_any_dtype(values) or values.map(
                lambda v: isinstance(v, (dt.date, dt.datetime))).any():
            values = values.map(lambda v: v.isoformat() if hasattr(v, "isoformat") else ("" if v is None else str(v)))
        if isinstance(values.dtype, pd.Int64Dtype):  # NULL as the fill value, not a float NaN
            data[name] = ("row", values.to_numpy("int64", na_value=INT_FILL))
            continue
        if values.dtype == object:
            values = values.map(lambda v: "" if v is None or (isinstance(v, float) and np.isnan(v)) else str(v))
            values = values.astype(str)
        data[name] = ("row", values.to_numpy())
    ds = xr.Dataset(data, coords={"row": np.arange(len(df))})
    for name in df.columns:
        if isinstance(df[name].dtype, pd.Int64Dtype) and df[name].isna().any():
            ds[name].encoding["_FillValue"] = INT_FILL
            if name in FILL_MEANINGS:
                ds[name].attrs["comment"] = FILL_MEANINGS[name]
    for name in df.columns:
        if (unit := column_unit(name, _is_numeric(df[name]))) is not None:
            ds[name].attrs["units"] = unit
    return ds


def _is_numeric(values: pd.Series) -> bool:
    return pd.api.types.is_numeric_dtype(values) and not pd.api.types.is_bool_dtype(values)


def column_units(df: pd.DataFrame) -> dict[str, str | None]:
    """Every column's unit (None: text or flag)."""
    return {name: column_unit(name, _is_numeric(df[name])) for name in df.columns}


def write_table(df: pd.DataFrame, path: Path, fmt: str, title: str) -> None:
    """Write one table as CSV (empty cell = NULL), Parquet or netCDF (units as attributes)."""
    if fmt == "csv":
        df.to_csv(path, index=False)
    elif fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pandas(df, preserve_index=False)
        units = column_units(df)
        table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                               b"drawlab_units": json.dumps(units).encode()})
        pq.write_table(table, path)
    elif fmt == "netcdf":
        ds = _for_netcdf(df)
        ds.attrs.update(title=f"drawlab {title}", source=f"drawlab {__version__}")
        ds.to_netcdf(path)
    else:
        raise ValueError(f"unknown format {fmt!r}; known: {', '.join(FORMATS)}")


def _scheme_label(ds: xr.Dataset, path: Path) -> str:
    """The grid's ``scheme`` attribute, else D<dip>-W<width cm> from its attributes, else the file name."""
    if isinstance(ds.attrs.get("scheme"), str) and ds.attrs["scheme"]:
        return ds.attrs["scheme"]
    if "dip_deg" in ds.attrs and "ore_width_m" in ds.attrs:
        return scheme_label(float(ds.attrs["dip_deg"]), float(ds.attrs["ore_width_m"]))
    return path.stem


def _as_stored(ds: xr.Dataset) -> xr.Dataset:
    """``ds`` with every variable's on-disk encoding kept, and no fill value added where it had none."""
    for variable in ds.variables.values():
        variable.encoding.setdefault("_FillValue", None)
    return ds


def grid_index(labels: list[str], datasets: list[xr.Dataset], files: list[Path]) -> xr.Dataset:
    """The root group: one row per scheme (its group name, source file, dip, width, length unit)."""
    def attr(name: str) -> np.ndarray:
        return np.array([float(ds.attrs.get(name, np.nan)) for ds in datasets])

    return xr.Dataset(
        {"source_file": ("scheme", [p.name for p in files], {"long_name": "grid file the group was copied from"}),
         "length_unit": ("scheme", [str(ds.attrs.get("length_unit", "")) for ds in datasets],
                         {"long_name": "unit of the group's lengths (x, z, heights)"}),
         "dip_deg": ("scheme", attr("dip_deg"), {"long_name": "dip of the ore body", "units": "degree"}),
         "ore_width_m": ("scheme", attr("ore_width_m"), {"long_name": "ore body width", "units": "m"})},
        # a label variable, not a coordinate variable: CF wants those numeric (CF 1.8 §6.1)
        coords={"label": ("scheme", labels, {"long_name": "scheme label, also the name of its group"})},
        attrs={"Conventions": CONVENTIONS,
               "title": "drawlab theoretical grids of every scheme, one netCDF group per scheme",
               "source": f"drawlab {__version__}",
               "history": f"{dt.datetime.now(dt.UTC):%Y-%m-%dT%H:%M:%SZ} collected by drawlab {__version__}",
               "comment": GRIDS_LAYOUT},
    )


def collect_grids(grids_dir: Path | None) -> tuple[xr.Dataset | None, dict[str, xr.Dataset], list[Path], str]:
    """Every ``grids_dir/*.nc`` as it is, keyed by scheme label, and the root index (``GRIDS_LAYOUT``).

    Returns (index dataset or None, {label: grid}, files read, note). A label is the grid's
    ``scheme`` attribute; when two files share one, every group is named after its file.
    """
    files = sorted(Path(grids_dir).glob("*.nc")) if grids_dir and Path(grids_dir).is_dir() else []
    if not files:
        return None, {}, [], f"no theoretical grids in {grids_dir} (*.nc): {GRIDS_FILE} not written"
    datasets = []
    for path in files:
        with NETCDF_LOCK, xr.open_dataset(path, engine="netcdf4") as ds:
            datasets.append(ds.load())
    labels = [_scheme_label(ds, path) for ds, path in zip(datasets, files)]
    if len(set(labels)) < len(labels):
        labels = [path.stem for path in files]
    groups = {label: _as_stored(ds) for label, ds in zip(labels, datasets)}
    return grid_index(labels, datasets, files), groups, files, f"collected {len(files)} grid files"


def write_grids(index: xr.Dataset, groups: dict[str, xr.Dataset], path: Path) -> None:
    """The index as the root group and every grid as a group of its own, in one netCDF4 file."""
    with NETCDF_LOCK:
        index.to_netcdf(path, mode="w", engine="netcdf4", format="NETCDF4",
                        encoding={name: {"_FillValue": None} for name in index.variables})
        for label, ds in groups.items():
            ds.to_netcdf(path, mode="a", group=label, engine="netcdf4", format="NETCDF4")


def read_grid(path: Path | str, scheme: str) -> xr.Dataset:
    """One scheme's grid from an export's ``theoretical_grids.nc``, as in its own grid file.

    Its encodings are kept as stored, so ``read_grid(...).to_netcdf(f)`` writes the grid
    file again (no fill values added to coordinates).
    """
    with NETCDF_LOCK, xr.open_dataset(path, group=scheme, engine="netcdf4") as ds:
        return _as_stored(ds.load())


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class MissingRequirement(ImportError):
    """A format needs a Python package that is not installed."""


def check_format(fmt: str) -> None:
    """Raise ValueError for an unknown format, MissingRequirement when a package it needs is missing."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; known: {', '.join(FORMATS)}")
    for module in FORMAT_MODULES[fmt]:
        if importlib.util.find_spec(module) is None:
            raise MissingRequirement(f"--format {fmt} needs the Python package {module}, which is not installed "
                                     f"(pip install {module}); nothing was written")


class NoGrids(Exception):
    """Fitted schemes, but no grid files where the export looks: it could not include them."""


def _has_grids(folder: Path) -> bool:
    return folder.is_dir() and any(folder.glob("*.nc"))


def locate_grids(url: str, out: Path) -> tuple[Path, str | None]:
    """The grids folder to export and how it was found: ``out/grids`` when it holds grid files
    (note None), else the newest recorded run's grids folder that does (a note says which).

    Raises NoGrids when neither holds any while the database has a usable default fit (its
    grid belongs in the export); without one, ``out/grids`` is returned (nothing to grid)."""
    from sqlalchemy import text
    from sqlalchemy.exc import SQLAlchemyError
    from sqlalchemy.orm import Session

    from pipeline.store.readonly import read_only_engine
    from pipeline.store.runlog import grids_of_runs

    own = Path(out) / "grids"
    if _has_grids(own):
        return own, None
    engine = read_only_engine(url)
    try:
        with Session(engine) as session:
            fitted = session.execute(text("SELECT COUNT(*) FROM scheme_fit WHERE status <> 'failed'")).scalar()
            try:
                runs = grids_of_runs(session)
            except SQLAlchemyError:  # a database from before runs recorded their folder (read as it is)
                runs = []
            session.rollback()
    finally:
        engine.dispose()
    for run_id, folder in runs:
        if _has_grids(Path(folder)):
            return Path(folder), f"grids read from {folder}, where run {run_id} wrote them (none in {own})"
    if fitted:
        looked = ", ".join(dict.fromkeys([str(own), *(folder for _, folder in runs)]))
        raise NoGrids(f"no theoretical grids in {looked}: {GRIDS_FILE} cannot be written for the {fitted} fitted "
                      f"scheme{'s' if fitted != 1 else ''}, so nothing was exported (drawlab run --out {out} or "
                      f"drawlab grid --out {out} writes them)")
    return own, None


def export_all(url: str, out_dir: Path, fmt: str = "csv", grids_dir: Path | None = None,
               length_unit: str | None = None, grids_note: str | None = None) -> list[Path]:
    """Write every export table in ``fmt`` (csv|parquet|netcdf), the grids and the manifest.

    Checks the format's requirements and reads the database (read-only) before it creates
    anything; every file is written whole or not at all. Returns the paths written,
    ``manifest.json`` last. ``grids_note``: how ``grids_dir`` was found, for the manifest's notes.
    """
    from pipeline.store.readonly import read_only_engine

    check_format(fmt)
    engine = read_only_engine(url)
    try:
        tables, unit = read_tables(engine, length_unit)
    finally:
        engine.dispose()
    grid_index_ds, groups, grid_files, note = collect_grids(grids_dir)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written, entries, notes = [], [], [grids_note, note] if grids_note else [note]
    for name, df in tables.items():
        path = out_dir / f"{name}{FORMATS[fmt]}"
        with replacing(path) as tmp:
            write_table(df, tmp, fmt, name)
        written.append(path)
        entries.append(dict(file=path.name, rows=len(df), sha256=_sha256(path),
                            columns=column_units(df)))
    grid_path = out_dir / GRIDS_FILE
    if grid_index_ds is not None:
        with replacing(grid_path) as tmp:
            write_grids(grid_index_ds, groups, tmp)
        written.append(grid_path)
        entries.append(dict(file=GRIDS_FILE, rows=None, sha256=_sha256(grid_path), layout=GRIDS_LAYOUT,
                            groups={label: {k: int(v) for k, v in ds.sizes.items()} for label, ds in groups.items()}))
    elif grid_path.exists():  # a stale file from an earlier export would contradict the manifest
        grid_path.unlink()
    tests = tables["tests"]
    manifest = dict(
        created_at_utc=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        drawlab_version=__version__, database=display_url(url), format=fmt, length_unit=unit,
        files=entries,
        inputs=dict(tests=[dict(test_id=t, content_sha256=h)
                           for t, h in zip(tests["test_id"], tests["content_sha256"])],
                    grids=[dict(file=str(p), sha256=_sha256(p)) for p in grid_files]),
        code_versions=sorted(set(tables["fits_all"]["code_version"].dropna())),
        values=VALUE_RULES,
        notes=notes,
    )
    manifest_path = out_dir / MANIFEST_FILE
    with replacing(manifest_path) as tmp:
        tmp.write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    written.append(manifest_path)
    return written


def export_command(fmt: str, out: Path, db: str | None) -> int:
    """CLI entry: export to ``out/export/<fmt>/`` with the grids ``locate_grids`` finds; exit code.

    2: nothing was written (unknown format, a missing package, no such database);
    1: the database or a file failed, or the grids of the fitted schemes are nowhere to be
    found (nothing written).
    """
    from sqlalchemy.exc import SQLAlchemyError

    from pipeline.core.errors import unwritable

    url = resolve_url(db)
    target = Path(out) / "export" / fmt
    try:
        check_format(fmt)  # a mistake in the options is said before the database is read
        grids_dir, grids_note = locate_grids(url, Path(out))
        paths = export_all(url, target, fmt, grids_dir=grids_dir, grids_note=grids_note)
    except (FileNotFoundError, MissingRequirement, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except NoGrids as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except (SQLAlchemyError, ImportError, OSError) as exc:
        if isinstance(exc, OSError) and (problem := unwritable(exc)) is not None:
            print(f"error: {problem}", file=sys.stderr)  # the user's --out, not a failure of ours
            return 2
        print(f"error: export from {display_url(url)} failed: {exc}", file=sys.stderr)
        return 1
    manifest = json.loads(paths[-1].read_text(encoding="utf-8"))
    rows = {e["file"]: e["rows"] for e in manifest["files"]}
    for path in paths:
        count = rows.get(path.name)
        print(f"wrote {path}" + (f" ({count} rows)" if count is not None else ""))
    for note in manifest["notes"]:
        print(f"note: {note}")
    return 0
