"""Stopes of stored schemes: the default fit in (as ``drawlab forecast`` reads it), rows and netCDF out.

``read_stope_inputs`` is ``pipeline.store.forecasts.read_forecast_inputs`` (the default
pooled fit, its covariance, the lab constants); ``store_stope`` replaces the rows of one
scheme and layout name (a Session in, nothing committed); ``stope_dataset`` /
``write_stope_file`` make the CF-1.8 netCDF of the points' fate under ``OUT/stope/``.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import xarray as xr
from sqlalchemy import delete
from sqlalchemy.orm import Session

from models import StopeCandidate, StopeLevelRow, StopeResult
from pipeline.model.forecast.curve import FLOW
from pipeline.model.forecast.scheme import ForecastInputs
from pipeline.model.stope.scheme import StopeResult as Result
from pipeline.model.stope.scheme import status_of
from pipeline.store.forecasts import read_forecast_inputs
from pipeline.store.netcdf import write_netcdf

STOPE_FORMAT = "1"
read_stope_inputs = read_forecast_inputs  # one reading of the default fit for forecasts and stopes


def _num(v) -> float | None:
    return None if v is None or not math.isfinite(float(v)) else float(v)


def _band(res: Result, name: str, q: int, k: int) -> float | None:
    return None if res.bands is None else _num(res.bands.values[name][q, k])


def store_stope(session: Session, inputs: ForecastInputs, res: Result, *, samples: int, seed: int) -> int:
    """Replace the scheme's stope on the layout's name with ``res``; the new row's id (no commit)."""
    lay, run = res.layout, res.run
    session.execute(delete(StopeResult).where(StopeResult.scheme_id == inputs.scheme_id,
                                              StopeResult.layout_name == res.file_layout.name))
    status, message = status_of(inputs, res, samples)
    metal = run.metal_recovery_cum()
    balance = run.balance_error()
    last = lay.count - 1
    row = StopeResult(
        scheme_id=inputs.scheme_id, fit_id=inputs.fit_id, layout_name=res.file_layout.name,
        layout_sha256=res.file_layout.sha256, length_unit=lay.length_unit, scale=lay.scale, status=status,
        message=message, searched=res.search is not None and res.search.best is not None, sublevels=lay.count,
        sublevel_interval=lay.interval, cutoff=lay.cutoff, resolution=lay.resolution, increments=lay.increments,
        samples=0 if res.bands is None else res.bands.samples, seed=seed,
        covariance=inputs.covariance_note if res.bands is not None else "none",
        ore_grade=lay.ore_grade, waste_grade=lay.waste_grade, ore_in_place=run.ore_in_place,
        recovery=float(run.recovery_cum()[-1]), dilution=float(run.dilution_cum()[-1]),
        recovery_p05=_band(res, "recovery_cum", 0, last), recovery_p95=_band(res, "recovery_cum", 2, last),
        dilution_p05=_band(res, "dilution_cum", 0, last), dilution_p95=_band(res, "dilution_cum", 2, last),
        metal_recovery=None if metal is None else _num(metal[-1]), ore_left=run.sublevels[-1].ore_left,
        balance_error=_num(np.nanmax(balance)) if np.isfinite(balance).any() else None,
        dilution_limit=None if res.search is None else res.search.dilution_limit)
    session.add(row)
    session.flush()
    rec, dil, rc, dc = run.recovery(), run.dilution(), run.recovery_cum(), run.dilution_cum()
    grade = run.drawn_grade()
    session.execute(StopeLevelRow.__table__.insert(), [dict(
        stope_id=row.id, sublevel=s.index, drawpoint_x=s.drawpoint[0], drawpoint_z=s.drawpoint[1],
        drift_offset=lay.offsets[k], slice_ore=s.slice_ore, drawn=s.stop, reached_cutoff=bool(s.reached),
        ore_drawn=s.ore_drawn, waste_drawn=s.waste_drawn, iez_area=_num(s.iez_area), recovery=_num(rec[k]),
        dilution=_num(dil[k]), recovery_cum=float(rc[k]), dilution_cum=float(dc[k]), ore_left=s.ore_left,
        ore_left_footwall=s.ore_left_footwall, drawn_grade=None if grade is None else _num(grade[k]),
        balance_error=_num(balance[k]),
        **{f"{name}_p{p:02d}": _band(res, name, q, k) for name in ("recovery", "dilution")
           for q, p in ((0, 5), (1, 50), (2, 95))},
        **{f"{name}_p{p:02d}": _band(res, name, q, k) for name in ("recovery_cum", "dilution_cum")
           for q, p in ((0, 5), (2, 95))})
        for k, s in enumerate(run.sublevels)])
    if res.search is not None:
        session.execute(StopeCandidate.__table__.insert(), [dict(
            stope_id=row.id, sublevel_interval=c.interval, drift_offset=c.offset, cutoff=c.cutoff,
            recovery=c.recovery, dilution=c.dilution, metal_recovery=_num(c.metal_recovery),
            sublevels_reached=c.reached, pareto=c.pareto, best=i == res.search.best)
            for i, c in enumerate(res.search.candidates)])
    return row.id


def stope_path(out_dir: Path | str, label: str, layout_name: str) -> Path:
    """``OUT/stope/drawlab_stope_D55-W40_NAME.nc``."""
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", layout_name)
    return Path(out_dir) / "stope" / f"drawlab_stope_{label}_{safe}.nc"


def stope_figure_paths(out_dir: Path | str, label: str, layout_name: str) -> tuple[Path, Path]:
    """``OUT/stope/stope_D55-W40_NAME_sections.png`` and ``..._front.png``."""
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", layout_name)
    base = Path(out_dir) / "stope" / f"stope_{label}_{safe}"
    return base.with_name(base.name + "_sections.png"), base.with_name(base.name + "_front.png")


def stope_dataset(inputs: ForecastInputs, res: Result) -> xr.Dataset:
    """The points' fate, the sublevels' figures and their increments as a CF-1.8 dataset."""
    lay, run = res.layout, res.run
    u = lay.length_unit
    area, frac = f"{u}2", dict(units="1")
    pts, subs = run.points, run.sublevels
    n_inc = max(s.drawn.size for s in subs)

    def padded(attr):
        out = np.full((len(subs), n_inc), np.nan)
        for k, s in enumerate(subs):
            v = getattr(s, attr)
            if v is not None:
                out[k, :v.size] = v
        return out

    last = run.positions[-1]
    x_end = np.full(pts.size, np.nan)
    z_end = np.full(pts.size, np.nan)
    x_end[last.index], z_end[last.index] = last.x, last.z
    coords = {
        "sublevel": ("sublevel", np.arange(1, lay.count + 1, dtype=np.int32), dict(long_name="sublevel, 1 = highest")),
        "percentile": ("percentile", np.array([5.0, 50.0, 95.0]), dict(long_name="percentile of the sampled figures",
                                                                        units="percent")),
    }
    data = {
        "x0": ("cell", pts.x0, dict(long_name="material point's starting x (cell centre)", units=u)),
        "z0": ("cell", pts.z0, dict(long_name="material point's starting z", units=u)),
        "ore": ("cell", pts.ore.astype(np.int8), dict(long_name="1: ore, 0: waste", flag_values=np.array([0, 1], np.int8),
                                                      flag_meanings="waste ore")),
        "mass": ("cell", pts.side ** 2 * pts.h ** 2, dict(long_name="the cell's mass as its starting area, per unit thickness",
                                                          units=area)),
        "drawn_by": (("sublevel", "cell"), run.fates, dict(long_name="mass of the cell drawn by each sublevel", units=area)),
        "mass_left": ("cell", pts.mass, dict(long_name="mass of the cell not drawn by any sublevel", units=area)),
        "x_end": ("cell", x_end, dict(long_name="x after the last sublevel (NaN: all drawn)", units=u)),
        "z_end": ("cell", z_end, dict(long_name="z after the last sublevel (NaN: all drawn)", units=u)),
        "drawpoint_x": ("sublevel", np.array([s.drawpoint[0] for s in subs]), dict(units=u)),
        "drawpoint_z": ("sublevel", np.array([s.drawpoint[1] for s in subs]), dict(units=u)),
        "stop_drawn": ("sublevel", np.array([s.stop for s in subs]), dict(long_name="Q at the stop", units=area)),
        "recovery": ("sublevel", run.recovery(), dict(long_name="ore drawn / the sublevel's slice's ore", **frac)),
        "dilution": ("sublevel", run.dilution(), dict(long_name="waste drawn / drawn", **frac)),
        "recovery_cum": ("sublevel", run.recovery_cum(), dict(long_name="ore drawn / ore of the slices so far", **frac)),
        "dilution_cum": ("sublevel", run.dilution_cum(), dict(long_name="waste drawn / drawn, so far", **frac)),
        "ore_left": ("sublevel", np.array([s.ore_left for s in subs]), dict(units=area)),
        "ore_left_footwall": ("sublevel", np.array([s.ore_left_footwall for s in subs]),
                              dict(long_name="ore left on the footwall side of the flow axis", units=area)),
        "increment_drawn": (("sublevel", "increment"), padded("drawn"), dict(long_name="Q at each increment's end",
                                                                              units=area)),
        "increment_mass": (("sublevel", "increment"), padded("mass"), dict(long_name="mass drawn", units=area)),
        "increment_ore": (("sublevel", "increment"), padded("ore"), dict(long_name="ore mass drawn", units=area)),
        "increment_area": (("sublevel", "increment"), padded("area"),
                           dict(long_name="current area of what was drawn (the tracker)", units=area)),
        "increment_law_area": (("sublevel", "increment"), padded("exact_area"),
                               dict(long_name="area the law's IEZ gained (quadrature)", units=area)),
    }
    if res.bands is not None:
        for name, v in res.bands.values.items():
            data[f"{name}_band"] = (("percentile", "sublevel"), v, dict(long_name=f"{name} over parameter samples", **frac))
    attrs = dict(
        Conventions="CF-1.8", title=f"drawlab stope, scheme {inputs.label}, layout {res.file_layout.name}",
        institution="drawlab", source="pipeline.model.stope (docs/stope.md)", scheme=inputs.label,
        layout=res.file_layout.name, layout_sha256=res.file_layout.sha256, length_unit=u, scale=float(lay.scale),
        design=lay.design_label(), sublevels=int(lay.count), cell_size=float(pts.h),
        ore_in_place=float(run.ore_in_place), fit_method=inputs.fit_method, fit_status=inputs.fit_status,
        fit_length_unit=inputs.length_unit, stope_format=STOPE_FORMAT,
        **{k: float(getattr(inputs.params, k)) for k in (*FLOW, "z_l")})
    return xr.Dataset(data, coords=coords, attrs=attrs)


def write_stope_file(ds: xr.Dataset, path: Path) -> Path:
    """Write atomically (``pipeline.store.netcdf.write_netcdf``)."""
    encoding = {name: {"_FillValue": None} for name in ds.coords}
    encoding.update({name: {"_FillValue": None} if ds[name].dtype.kind in "iu" else
                     {"dtype": "float64", "_FillValue": np.nan} for name in ds.data_vars})
    return write_netcdf(ds, path, encoding)
