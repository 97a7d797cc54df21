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
``theoretical_grids.nc``: every scheme's grid from ``grids_dir/*.nc`` stacked on a
``scheme`` dimension (skipped, with a note, when there are none). ``manifest.json`` lists
the files with row counts, sha256 and the unit of every column, the tests' content hashes,
the grid files read, the drawlab version, the (password-free) database URL and the time.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr
from sqlalchemy import Engine

from pipeline import __version__
from pipeline.db import display_url, resolve_url
from pipeline.fits.observations import LENGTH_UNITS_M

FORMATS = {"csv": ".csv", "parquet": ".parquet", "netcdf": ".nc"}
GRIDS_FILE = "theoretical_grids.nc"
MANIFEST_FILE = "manifest.json"

TABLE_SQL = {
    "fits_default": "SELECT * FROM scheme_fit ORDER BY dip_deg DESC, ore_width_m DESC",
    "fits_all": "SELECT * FROM scheme_fit_all ORDER BY dip_deg DESC, ore_width_m DESC, method, repetition",
    "marker_discharge": (
        "SELECT ts.dip_deg, ts.ore_width_m, ts.repetition, md.* FROM marker_discharge md "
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
    """Rows of ``sql`` as a DataFrame (a read-only transaction, rolled back)."""
    from pipeline.query import read_only_rows

    columns, rows = read_only_rows(engine, sql)
    return pd.DataFrame.from_records(rows, columns=columns)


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
    renames = {"length_unit": "fit_length_unit", "seconds": "fit_time_s", "created_at": "created_at_utc",
               "z_l": f"z_l_{unit}", "z_l_low": f"z_l_ci_low_{unit}", "z_l_high": f"z_l_ci_high_{unit}"}
    for column in ("z_l", "z_l_low", "z_l_high"):
        df[column] = df[column].astype(float) * factor
    for beta, alpha in (("beta", "alpha"), ("beta1", "alpha1")):
        scale = factor ** (2.0 - df[alpha].astype(float))
        for stat in _STATS:
            df[beta + stat] = df[beta + stat].astype(float) * scale
            renames[beta + stat] = f"{beta}{stat}_{unit}_pow_2_minus_{alpha}"
    for flag in ("stale", "is_default"):
        df[flag] = df[flag].astype(bool)
    return df.rename(columns=renames)


def read_tables(engine: Engine, unit: str | None = None) -> tuple[dict[str, pd.DataFrame], str]:
    """Every export table (tidy), and the length unit the fits are given in."""
    tables = {name: read_table(engine, sql) for name, sql in TABLE_SQL.items()}
    unit = unit or export_length_unit(tables["fits_all"])
    if unit not in LENGTH_UNITS_M:
        raise ValueError(f"unknown length unit {unit!r}; known: {', '.join(LENGTH_UNITS_M)}")
    for name in ("fits_default", "fits_all"):
        tables[name] = tidy_fits(tables[name], unit)
    tables["tests"] = tables["tests"].rename(columns={"ingested_at": "ingested_at_utc"})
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
        if values.dtype == object:
            values = values.map(lambda v: "" if v is None or (isinstance(v, float) and np.isnan(v)) else str(v))
            values = values.astype(str)
        data[name] = ("row", values.to_numpy())
    ds = xr.Dataset(data, coords={"row": np.arange(len(df))})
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
        return f"D{float(ds.attrs['dip_deg']):g}-W{float(ds.attrs['ore_width_m']) * 100:g}"
    return path.stem


def _bool_as_float(ds: xr.Dataset) -> xr.Dataset:
    """Boolean variables as 1.0/0.0, so that cells outside a scheme's grid can be NaN."""
    out = ds.copy()
    for name, var in ds.data_vars.items():
        if var.dtype == bool:
            out[name] = var.astype(float)
            out[name].attrs = {**var.attrs, "comment": "1 true, 0 false, NaN outside this scheme's grid"}
    return out


def _one_lattice(indexes, rtol: float = 1e-6) -> bool:
    """True when every index is regular with one common step and offsets on that lattice."""
    try:
        values = [np.asarray(i, float) for i in indexes]
    except (TypeError, ValueError):  # not numbers
        return False
    reference = next((v for v in values if v.size >= 2), None)
    if reference is None:  # single values only: their union is small
        return True
    step = float(np.diff(reference).mean())
    if not step > 0:
        return False
    for v in values:
        if v.size >= 2 and not np.allclose(np.diff(v), step, rtol=rtol, atol=0.0):
            return False
        offset = (v[0] - reference[0]) / step
        if abs(offset - round(offset)) > 1e-6:
            return False
    return True


def align_for_stacking(datasets: list[xr.Dataset]) -> list[xr.Dataset]:
    """Make the datasets concatenable along a new dimension, padding with NaN where needed.

    A dimension whose coordinate values are equal in all files, or lie on one regular
    lattice (same spacing, offsets a whole number of steps apart), is left to
    ``xr.concat``'s outer join (the union of the values).
    Any other dimension becomes ``<dim>_index`` with its coordinate kept per scheme
    (e.g. ``x(scheme, x_index)``), and every dimension is padded at its end to the longest.
    """
    dims = sorted(set().union(*(ds.dims for ds in datasets)))
    needs_padding = False
    for dim in dims:
        having = [ds for ds in datasets if dim in ds.dims]
        if all(dim in ds.indexes for ds in having):
            indexes = [ds.indexes[dim] for ds in having]
            if all(i.equals(indexes[0]) for i in indexes) or _one_lattice(indexes):
                union = indexes[0]
                for index in indexes[1:]:
                    union = union.union(index)
                needs_padding |= any(len(index) != len(union) for index in indexes)
                continue
            datasets = [ds.drop_indexes(dim).rename_dims({dim: f"{dim}_index"}) if dim in ds.dims else ds
                        for ds in datasets]
            dim = f"{dim}_index"
        longest = max(ds.sizes.get(dim, 0) for ds in datasets)
        if any(ds.sizes.get(dim, longest) != longest for ds in datasets):
            needs_padding = True
            datasets = [ds.pad({dim: (0, longest - ds.sizes[dim])}) if dim in ds.dims else ds for ds in datasets]
    return [_bool_as_float(ds) for ds in datasets] if needs_padding else datasets


def stack_grids(grids_dir: Path | None) -> tuple[xr.Dataset | None, list[Path], str]:
    """Every ``grids_dir/*.nc`` stacked on a new ``scheme`` dimension (see ``align_for_stacking``).

    Global attributes equal in all files stay global; the others become coordinates along
    ``scheme`` (e.g. ``alpha(scheme)``; title, source, history, comment as ``grid_<name>``).
    Grids in different length units are not stacked. Returns (dataset or None, files, note).
    """
    files = sorted(Path(grids_dir).glob("*.nc")) if grids_dir and Path(grids_dir).is_dir() else []
    if not files:
        return None, [], f"no theoretical grids in {grids_dir} (*.nc): {GRIDS_FILE} not written"
    datasets = []
    for path in files:
        with xr.open_dataset(path) as ds:
            datasets.append(ds.load())
    units = {str(ds.attrs.get("length_unit", "")) for ds in datasets}
    if len(units) > 1:
        return None, files, f"grids use different length units ({', '.join(sorted(units))}): not stacked"
    labels = [_scheme_label(ds, path) for ds, path in zip(datasets, files)]
    if len(set(labels)) < len(labels):
        labels = [path.stem for path in files]
    common, varying = {}, {}
    for key in dict.fromkeys(k for ds in datasets for k in ds.attrs):
        values = [ds.attrs.get(key) for ds in datasets]
        if len({repr(np.asarray(v).tolist()) for v in values}) == 1:
            common[key] = values[0]
            continue
        plain = [v if np.ndim(v) == 0 and isinstance(v, (int, float, np.number)) else str(v) for v in values]
        name = f"grid_{key}" if key in ("title", "source", "history", "comment", "scheme") else key
        varying[name] = ("scheme", np.array(plain if len({type(v) for v in plain}) == 1 else list(map(str, plain))))
    parts = [ds.drop_attrs(deep=False).expand_dims(scheme=[label])
             for ds, label in zip(align_for_stacking(datasets), labels)]
    stacked = xr.concat(parts, dim="scheme", join="outer", combine_attrs="override", coords="different",
                        compat="equals")
    stacked = stacked.assign_coords(source_file=("scheme", [p.name for p in files]), **varying)
    for name, variable in stacked.variables.items():  # the files' encodings (int8 zone, ...) may not hold NaN
        variable.encoding = {"zlib": True, "complevel": 4} if name in stacked.data_vars else {}
    stacked.attrs = {**common, "title": "drawlab theoretical grids of every scheme, stacked on 'scheme'",
                     "comment": "each scheme's grid as in its own file (source_file); cells outside a scheme's "
                                "grid are NaN",
                     "history": f"{dt.datetime.now(dt.UTC):%Y-%m-%dT%H:%M:%SZ} stacked by drawlab {__version__}"}
    return stacked, files, f"stacked {len(files)} grid files"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def export_all(url: str, out_dir: Path, fmt: str = "csv", grids_dir: Path | None = None,
               length_unit: str | None = None) -> list[Path]:
    """Write every export table in ``fmt`` (csv|parquet|netcdf), the stacked grids and the manifest.

    Reads the database read-only. Returns the paths written, ``manifest.json`` last.
    """
    from pipeline.query import read_only_engine

    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; known: {', '.join(FORMATS)}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    engine = read_only_engine(url)
    try:
        tables, unit = read_tables(engine, length_unit)
    finally:
        engine.dispose()
    written, entries, notes = [], [], []
    for name, df in tables.items():
        path = out_dir / f"{name}{FORMATS[fmt]}"
        write_table(df, path, fmt, name)
        written.append(path)
        entries.append(dict(file=path.name, rows=len(df), sha256=_sha256(path),
                            columns=column_units(df)))
    grids, grid_files, note = stack_grids(grids_dir)
    notes.append(note)
    grid_path = out_dir / GRIDS_FILE
    if grids is not None:
        grids.to_netcdf(grid_path)
        written.append(grid_path)
        entries.append(dict(file=GRIDS_FILE, rows=None, sha256=_sha256(grid_path),
                            dims={k: int(v) for k, v in grids.sizes.items()},
                            schemes=list(map(str, grids.scheme.values))))
    elif grid_path.exists():  # a stale stack from an earlier export would contradict the manifest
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
        notes=notes,
    )
    manifest_path = out_dir / MANIFEST_FILE
    manifest_path.write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    written.append(manifest_path)
    return written


def export_command(fmt: str, out: Path, db: str | None) -> int:
    """CLI entry: export to ``out/export/<fmt>/`` reading grids from ``out/grids/``; exit code."""
    from sqlalchemy.exc import SQLAlchemyError

    url = resolve_url(db)
    target = Path(out) / "export" / fmt
    try:
        paths = export_all(url, target, fmt, grids_dir=Path(out) / "grids")
    except FileNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (SQLAlchemyError, ValueError, ImportError) as exc:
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
