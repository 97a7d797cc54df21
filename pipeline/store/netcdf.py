"""netCDF files written whole or not at all, and one lock for every netCDF call.

The netCDF-C/HDF5 libraries are not thread-safe (concurrent use from grid tasks in
threads crashed the process): every netCDF read or write in drawlab holds ``NETCDF_LOCK``.
"""

from __future__ import annotations

import threading
from pathlib import Path

import xarray as xr

from pipeline.core.tempfiles import replacing

NETCDF_LOCK = threading.RLock()


def write_netcdf(ds: xr.Dataset, path: Path | str, encoding: dict) -> Path:
    """Write ``ds`` to ``path`` (netCDF4, uncompressed) under a temporary name, then rename it
    over the old file, so a reader finds a whole file or none."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with replacing(path) as tmp, NETCDF_LOCK:
        ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=encoding)
    return path
