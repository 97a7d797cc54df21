"""Forecasts of stored schemes: a scheme's default fit in, the curves' rows and netCDF out.

``read_forecast_inputs`` reads a scheme's default pooled fit (a Session, never
committing); ``store_forecast`` replaces the rows of one scheme and geometry name;
``forecast_dataset`` / ``write_forecast_file`` make the CF-1.8 netCDF under
``OUT/forecast/``.

The fit's covariance is not stored: ``fit_result`` keeps each parameter's standard error
and its 95 % interval exp(ln estimate -+ 1.96 SE_ln) (``pipeline.model.fits.result``), not
the correlations (``r_a``, ``r_b`` are the regressions' correlation coefficients, not
correlations between estimates). The sampling covariance is built from what is stored plus
what can be recomputed: the log-scale standard errors SE_ln = ln(ci_high / ci_low) /
(2 x 1.96) (which include z_L's uncertainty when z_L was estimated), and, for a robust
default fit, the correlations of the observed information at the stored estimates,
recomputed from the scheme's markers exactly as the fit computed it (``fit_correlation``).
Without them (another method, or an information matrix that is not positive definite) the
covariance is diagonal; each result says which in its message.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import xarray as xr
from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from models import ForecastPoint, ForecastResult, Marker, Scheme, Test
from models.analysis import FitResult as FitRow
from models.analysis import default_fit_of
from pipeline.core.errors import UserError
from pipeline.core.units import LENGTH_UNITS_M
from pipeline.model.fits.result import Z95
from pipeline.model.forecast.curve import FLOW, Forecast
from pipeline.model.forecast.geometry import OreGeometry
from pipeline.model.forecast.plausibility import ModelExtent
from pipeline.model.forecast.scheme import CORRELATED_NOTE, COVARIANCE_NOTE, ForecastInputs, status_of, warnings_of
from pipeline.model.theory import TwoZoneParams
from pipeline.store.netcdf import write_netcdf

FORECAST_FORMAT = "1"


def log_covariance(fit: FitRow) -> np.ndarray | None:
    """Diagonal log-scale covariance from the stored intervals (or SE / estimate); None if missing."""
    variances = []
    for name in FLOW:
        est, lo, hi, se = (getattr(fit, name), getattr(fit, f"{name}_ci_low"), getattr(fit, f"{name}_ci_high"),
                           getattr(fit, f"{name}_se"))
        if lo is not None and hi is not None and lo > 0 and hi > lo:
            s = math.log(hi / lo) / (2 * Z95)
        elif se is not None and est and math.isfinite(se):
            s = se / est  # delta method
        else:
            return None
        variances.append(s * s)
    return np.diag(variances)


def fit_correlation(session: Session, scheme_id: int, fit: FitRow) -> np.ndarray | None:
    """Correlations of ln(alpha, beta, alpha1, beta1, f) of a robust default fit, or None."""
    cov = observed_log_covariance(session, scheme_id, fit)
    if cov is None:
        return None
    sd = np.sqrt(np.diag(cov))
    return cov / np.outer(sd, sd)


def observed_log_covariance(session: Session, scheme_id: int, fit: FitRow) -> np.ndarray | None:
    """Inverse observed information on ln(alpha, beta, alpha1, beta1, f) of a robust fit, or None.

    The observed information of the robust likelihood at the stored estimates, from the
    scheme's markers, as ``pipeline.model.fits.robust.fit_robust`` forms it (a contamination
    probability on its lower end 0 held, the rest conditional on it).
    """
    from pipeline.model.fits import robust
    from pipeline.store.analysis import load_scheme

    needed = (*FLOW, "sigma", "p_misread", "p_lost", "z_l")
    if fit.method != robust.METHOD or any(getattr(fit, k) is None for k in needed):
        return None
    obs = load_scheme(session, scheme_id, fit.length_unit).observations
    return robust.flow_log_covariance(obs, fit.z_l, {k: getattr(fit, k) for k in needed})


def read_forecast_inputs(session: Session, label: str) -> ForecastInputs:
    """The scheme's default pooled fit and lab constants; UserError when there is none to use."""
    scheme = session.execute(select(Scheme).where(Scheme.label == label)).scalars().first()
    if scheme is None:
        known = session.execute(select(Scheme.label).order_by(Scheme.label)).scalars().all()
        raise UserError(f"--scheme: no scheme {label} in the database (known: {', '.join(known) or 'none; run drawlab run first'})")
    fit = session.scalars(default_fit_of(scheme.id)).first()
    if fit is None or fit.status == "failed" or None in [getattr(fit, k) for k in (*FLOW, "z_l")]:
        why = "has no default fit (run drawlab run first)" if fit is None else f"default fit failed: {fit.message}"
        raise UserError(f"--scheme: scheme {label} {why}")
    density, thickness = session.execute(
        select(func.avg(Test.bulk_density_kg_m3), func.avg(Test.model_thickness_m)).where(
            Test.scheme_id == scheme.id)).one()
    unit_m = LENGTH_UNITS_M[fit.length_unit]
    extent = model_extent(session, scheme.id, fit.length_unit)
    params = TwoZoneParams(*(getattr(fit, k) for k in FLOW), z_l=fit.z_l, dip_deg=scheme.dip_deg)
    cov, note = log_covariance(fit), COVARIANCE_NOTE
    corr = fit_correlation(session, scheme.id, fit) if cov is not None else None
    if corr is not None:
        sd = np.sqrt(np.diag(cov))
        cov, note = corr * np.outer(sd, sd), CORRELATED_NOTE
    return ForecastInputs(scheme.id, label, scheme.dip_deg, scheme.ore_width_m, fit.id, fit.method, fit.status,
                          fit.length_unit, params, cov, float(density) * float(thickness) * unit_m * unit_m, note,
                          extent)


def model_extent(session: Session, scheme_id: int, unit: str) -> ModelExtent | None:
    """The box of the scheme's markers (x from its least to its largest x0, z up to its highest
    z0) in ``unit``: the lab model the fit describes; None without markers."""
    x_min, x_max, z_max = session.execute(
        select(func.min(Marker.x0_m), func.max(Marker.x0_m), func.max(Marker.z0_m))
        .join(Test, Test.id == Marker.test_pk).where(Test.scheme_id == scheme_id)).one()
    if x_min is None or not x_max > x_min or not z_max > 0:
        return None
    m = LENGTH_UNITS_M[unit]
    return ModelExtent(x_min / m, x_max / m, z_max / m)


def _num(v) -> float | None:
    return None if v is None or not math.isfinite(float(v)) else float(v)


def _at_stop(fc: Forecast) -> tuple[float | None, float | None]:
    if not math.isfinite(fc.stop_drawn):
        return None, None
    grade = fc.drawn_grade(fc.dilution_at_stop)
    metal = fc.metal_recovery(fc.stop_drawn, fc.recovery_at_stop, fc.dilution_at_stop)
    return (None if grade is None else _num(grade)), (None if metal is None else _num(metal))


def store_forecast(session: Session, inputs: ForecastInputs, geometry: OreGeometry, fc: Forecast, *,
                   samples: int, seed: int) -> int:
    """Replace the scheme's forecast on ``geometry.name`` with ``fc``; the new row's id (no commit)."""
    session.execute(delete(ForecastResult).where(ForecastResult.scheme_id == inputs.scheme_id,
                                                 ForecastResult.geometry_name == geometry.name))
    warnings = warnings_of(inputs, geometry, fc)
    status, message = status_of(inputs, fc, samples, warnings)
    grade_stop, metal_stop = _at_stop(fc)
    row = ForecastResult(
        scheme_id=inputs.scheme_id, fit_id=inputs.fit_id, geometry_name=geometry.name,
        geometry_sha256=geometry.sha256, length_unit=inputs.length_unit, status=status, message=message,
        warnings="; ".join(warnings) or None,
        ore_area=fc.ore_area, kg_per_drawn=inputs.kg_per_drawn, draws=int(fc.drawn.size), samples=fc.n_samples,
        seed=seed, covariance=inputs.covariance_note if fc.n_samples else "none", cutoff=fc.cutoff,
        ore_grade=geometry.ore_grade, waste_grade=geometry.waste_grade,
        dilution_entry_drawn=fc.dilution_entry.drawn, dilution_entry_x=fc.dilution_entry.x,
        dilution_entry_z=fc.dilution_entry.z, stop_drawn=_num(fc.stop_drawn),
        recovery_at_stop=_num(fc.recovery_at_stop), dilution_at_stop=_num(fc.dilution_at_stop),
        drawn_grade_at_stop=grade_stop, metal_recovery_at_stop=metal_stop)
    session.add(row)
    session.flush()
    grade = fc.drawn_grade(fc.dilution)
    rb, db = fc.recovery_band, fc.dilution_band
    session.execute(ForecastPoint.__table__.insert(), [dict(
        forecast_id=row.id, point=i, drawn=float(fc.drawn[i]), drawn_mass_kg=float(fc.drawn[i] * inputs.kg_per_drawn),
        recovery=float(fc.recovery[i]), dilution=float(fc.dilution[i]), waste_fraction=float(fc.waste_fraction[i]),
        iez_area=float(fc.iez_area[i]), recovery_p05=_num(rb[0, i]), recovery_p50=_num(rb[1, i]),
        recovery_p95=_num(rb[2, i]), dilution_p05=_num(db[0, i]), dilution_p50=_num(db[1, i]),
        dilution_p95=_num(db[2, i]), drawn_grade=None if grade is None else float(grade[i]))
        for i in range(fc.drawn.size)])
    return row.id


def forecast_path(out_dir: Path | str, label: str, geometry_name: str) -> Path:
    """``OUT/forecast/drawlab_forecast_D55-W40_default.nc``."""
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", geometry_name)
    return Path(out_dir) / "forecast" / f"drawlab_forecast_{label}_{safe}.nc"


def forecast_dataset(inputs: ForecastInputs, geometry: OreGeometry, fc: Forecast) -> xr.Dataset:
    """The curves as a CF-1.8 dataset on the dimension ``drawn``, with the ore polygon."""
    u = inputs.length_unit
    area = f"{u}2"
    frac = dict(units="1")
    coords = {
        "drawn": ("drawn", fc.drawn, dict(long_name="drawn quantity Q per unit model thickness", units=area)),
        "percentile": ("percentile", np.array([5.0, 50.0, 95.0]), dict(long_name="percentile of the sampled curves",
                                                                        units="percent")),
    }
    data = {
        "drawn_mass": ("drawn", fc.drawn * inputs.kg_per_drawn,
                       dict(long_name="drawn mass in the lab model (tests' density and thickness)", units="kg")),
        "recovery": ("drawn", fc.recovery, dict(long_name="ore recovery R = area(ore and IEZ) / area(ore)", **frac)),
        "dilution": ("drawn", fc.dilution, dict(long_name="dilution D = area(waste and IEZ) / area(IEZ)", **frac)),
        "waste_fraction": ("drawn", fc.waste_fraction,
                           dict(long_name="waste fraction arriving at the drawpoint, d area(waste and IEZ) / d area(IEZ)",
                                **frac)),
        "iez_area": ("drawn", fc.iez_area, dict(long_name="area of the IEZ of Q", units=area)),
        "mass_balance": ("drawn", fc.mass_balance, dict(long_name="area(IEZ) / Q (1 in zone A)", **frac)),
        "recovery_band": (("percentile", "drawn"), fc.recovery_band,
                          dict(long_name="recovery over parameter samples", **frac)),
        "dilution_band": (("percentile", "drawn"), fc.dilution_band,
                          dict(long_name="dilution over parameter samples", **frac)),
        "ore_x": ("vertex", geometry.in_unit(u)[:, 0], dict(long_name="ore polygon vertex x (counter-clockwise)", units=u)),
        "ore_z": ("vertex", geometry.in_unit(u)[:, 1], dict(long_name="ore polygon vertex z", units=u)),
    }
    grade = fc.drawn_grade(fc.dilution)
    if grade is not None:
        data["drawn_grade"] = ("drawn", grade, dict(long_name="grade of the drawn material (the geometry's grade unit)"))
    e = fc.dilution_entry
    attrs = dict(
        Conventions="CF-1.8", title=f"drawlab recovery and dilution forecast, scheme {inputs.label}, geometry {geometry.name}",
        institution="drawlab", source="pipeline.model.forecast (docs/forecast.md)", scheme=inputs.label,
        dip_deg=float(inputs.dip_deg), ore_width_m=float(inputs.ore_width_m), geometry=geometry.name,
        geometry_sha256=geometry.sha256, length_unit=u, fit_method=inputs.fit_method, fit_status=inputs.fit_status,
        samples=int(fc.n_samples), cutoff=float(fc.cutoff), ore_area=float(fc.ore_area),
        dilution_entry_drawn=float(e.drawn), dilution_entry_x=float(e.x), dilution_entry_z=float(e.z),
        stop_drawn=float(fc.stop_drawn), recovery_at_stop=float(fc.recovery_at_stop),
        dilution_at_stop=float(fc.dilution_at_stop), forecast_format=FORECAST_FORMAT,
        covariance=inputs.covariance_note if fc.n_samples else "none",
        warnings="; ".join(warnings_of(inputs, geometry, fc)),
        **{k: float(getattr(inputs.params, k)) for k in (*FLOW, "z_l")},
    )
    return xr.Dataset(data, coords=coords, attrs=attrs)


def write_forecast_file(ds: xr.Dataset, path: Path) -> Path:
    """Write atomically: a temporary name beside ``path``, then renamed over it."""
    encoding = {name: {"_FillValue": None} for name in ds.coords}
    encoding.update({name: {"dtype": "float64", "_FillValue": np.nan} for name in ds.data_vars})
    return write_netcdf(ds, path, encoding)
