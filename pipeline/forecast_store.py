"""Forecasts of stored schemes: read a scheme's default fit, store the curves, write netCDF.

The database and file side of ``pipeline.forecast``. ``read_forecast_inputs`` reads a
scheme's default pooled fit (a Session, never committing); ``store_forecast`` replaces the
rows of one scheme and geometry name; ``forecast_dataset`` / ``write_forecast_file`` make
the CF-1.8 netCDF under ``OUT/forecast/`` (written under a temporary name and renamed);
``forecast_command`` is the ``drawlab forecast`` body.

The fit's covariance is not stored: ``fit_result`` keeps each parameter's standard error
and its 95 % interval exp(ln estimate -+ 1.96 SE_ln) (``pipeline.fits.result``), not the
correlations (``r_a``, ``r_b`` are the regressions' correlation coefficients, not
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
import sys
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr
from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from models import ForecastPoint, ForecastResult, Scheme, Test, scheme_label
from models.analysis import FitResult as FitRow
from models.analysis import default_fit_of
from pipeline.errors import UserError
from pipeline.fits.observations import LENGTH_UNITS_M
from pipeline.fits.result import Z95
from pipeline.forecast.curve import FLOW, Forecast, forecast
from pipeline.forecast.defaults import default_geometry
from pipeline.forecast.geometry import GeometryError, OreGeometry, load_geometry
from pipeline.tempfiles import replacing
from pipeline.theory import TwoZoneParams

FORECAST_FORMAT = "1"
COVARIANCE_NOTE = ("diagonal on the log scale from the stored 95 % intervals (the fit's correlations are not "
                   "stored; the alpha1-beta1 trade-off is left out)")
CORRELATED_NOTE = ("log-scale standard errors from the stored 95 % intervals, correlations of the observed "
                   "information at the stored estimates (recomputed from the markers)")
_LABEL = re.compile(r"^D(\d+(?:\.\d+)?)-W(\d+(?:\.\d+)?)$", re.IGNORECASE)


@dataclass(frozen=True)
class ForecastInputs:
    """What a scheme's forecast is made from. Lengths in ``length_unit``."""

    scheme_id: int
    label: str
    dip_deg: float
    ore_width_m: float
    fit_id: int
    fit_method: str
    fit_status: str
    length_unit: str
    params: TwoZoneParams
    log_cov: np.ndarray | None  # 5 x 5 on ln(alpha, beta, alpha1, beta1, f); None: no usable SEs
    kg_per_drawn: float  # kg per length_unit**2 drawn: the tests' mean density x thickness
    covariance_note: str = COVARIANCE_NOTE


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
    scheme's markers, as ``pipeline.fits.robust.fit_robust`` forms it (a contamination
    probability on its lower end 0 held, the rest conditional on it).
    """
    from pipeline.analysis import load_scheme
    from pipeline.fits import robust

    needed = (*FLOW, "sigma", "p_misread", "p_lost", "z_l")
    if fit.method != robust.METHOD or any(getattr(fit, k) is None for k in needed):
        return None
    obs = load_scheme(session, scheme_id, fit.length_unit).observations
    model = robust._Model(obs, fit.z_l)
    v = np.concatenate([np.log([getattr(fit, k) for k in (*FLOW, "sigma")]), [fit.p_misread, fit.p_lost]])
    gradient = model.natural(v)[1]
    if not np.isfinite(gradient).all():
        return None
    hess = robust._hessian_natural(v, model)
    inner = [j for j in range(8) if not (j >= 6 and v[j] < robust.ACTIVE_P and gradient[j] > 0)]
    sub = hess[np.ix_(inner, inner)]
    try:
        if not np.isfinite(sub).all() or np.linalg.eigvalsh(sub).min() <= 0:
            return None
        return np.linalg.inv(sub)[:5, :5]
    except np.linalg.LinAlgError:
        return None


def parse_label(scheme: str) -> str:
    m = _LABEL.match(scheme.strip())
    if not m:
        raise UserError(f"--scheme {scheme!r} is not a label like D55-W40 (dip in degrees, ore width in cm)")
    return scheme_label(float(m.group(1)), float(m.group(2)) / 100)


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
    params = TwoZoneParams(*(getattr(fit, k) for k in FLOW), z_l=fit.z_l, dip_deg=scheme.dip_deg)
    cov, note = log_covariance(fit), COVARIANCE_NOTE
    corr = fit_correlation(session, scheme.id, fit) if cov is not None else None
    if corr is not None:
        sd = np.sqrt(np.diag(cov))
        cov, note = corr * np.outer(sd, sd), CORRELATED_NOTE
    return ForecastInputs(scheme.id, label, scheme.dip_deg, scheme.ore_width_m, fit.id, fit.method, fit.status,
                          fit.length_unit, params, cov, float(density) * float(thickness) * unit_m * unit_m, note)


def compute(inputs: ForecastInputs, geometry: OreGeometry, *, draws: int, samples: int, seed: int) -> Forecast:
    """The forecast of ``inputs``' default fit on ``geometry`` (converted to the fit unit)."""
    return forecast(geometry.in_unit(inputs.length_unit), inputs.params, draws=draws, log_cov=inputs.log_cov,
                    samples=samples if inputs.log_cov is not None else 0, seed=seed, cutoff=geometry.cutoff,
                    ore_grade=geometry.ore_grade, waste_grade=geometry.waste_grade)


def status_of(inputs: ForecastInputs, fc: Forecast, samples: int) -> tuple[str, str]:
    notes, status = [], "ok"
    if inputs.fit_status != "ok":
        status = "suspect"
        notes.append(f"the default fit is {inputs.fit_status}")
    if samples > 0 and fc.n_samples == 0:
        status = "suspect"
        notes.append("no bands: the fit has no usable standard errors")
    elif fc.n_samples:
        notes.append(f"bands from {fc.n_samples} samples, covariance: {inputs.covariance_note}")
    if not math.isfinite(fc.stop_drawn):
        notes.append(f"the waste fraction stays below the cutoff {fc.cutoff:g} on the whole curve")
    return status, "; ".join(notes)


def not_finite(fc: Forecast) -> str:
    """Which curves of ``fc`` hold a NaN or an infinity, and at how many points ('' if none)."""
    curves = dict(recovery=fc.recovery, dilution=fc.dilution, waste_fraction=fc.waste_fraction,
                  iez_area=fc.iez_area)
    bad = {name: int(np.count_nonzero(~np.isfinite(v))) for name, v in curves.items()}
    return ", ".join(f"{name} not finite at {n} of {fc.drawn.size} points" for name, n in bad.items() if n)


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
    status, message = status_of(inputs, fc, samples)
    grade_stop, metal_stop = _at_stop(fc)
    row = ForecastResult(
        scheme_id=inputs.scheme_id, fit_id=inputs.fit_id, geometry_name=geometry.name,
        geometry_sha256=geometry.sha256, length_unit=inputs.length_unit, status=status, message=message,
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
        institution="drawlab", source="pipeline.forecast (docs/forecast.md)", scheme=inputs.label,
        dip_deg=float(inputs.dip_deg), ore_width_m=float(inputs.ore_width_m), geometry=geometry.name,
        geometry_sha256=geometry.sha256, length_unit=u, fit_method=inputs.fit_method, fit_status=inputs.fit_status,
        samples=int(fc.n_samples), cutoff=float(fc.cutoff), ore_area=float(fc.ore_area),
        dilution_entry_drawn=float(e.drawn), dilution_entry_x=float(e.x), dilution_entry_z=float(e.z),
        stop_drawn=float(fc.stop_drawn), recovery_at_stop=float(fc.recovery_at_stop),
        dilution_at_stop=float(fc.dilution_at_stop), forecast_format=FORECAST_FORMAT,
        covariance=inputs.covariance_note if fc.n_samples else "none",
        **{k: float(getattr(inputs.params, k)) for k in (*FLOW, "z_l")},
    )
    return xr.Dataset(data, coords=coords, attrs=attrs)


def write_forecast_file(ds: xr.Dataset, path: Path) -> Path:
    """Write atomically: a temporary name beside ``path``, then renamed over it."""
    from pipeline.gridstore import NETCDF_LOCK

    path.parent.mkdir(parents=True, exist_ok=True)
    encoding = {name: {"_FillValue": None} for name in ds.coords}
    encoding.update({name: {"dtype": "float64", "_FillValue": np.nan} for name in ds.data_vars})
    with replacing(path) as tmp, NETCDF_LOCK:
        ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=encoding)
    return path


def load_geometry_option(path: Path | None, inputs: ForecastInputs) -> OreGeometry:
    """The ``--geometry`` file, or the scheme's default geometry; refusals as one-line UserErrors."""
    if path is None:
        return default_geometry(inputs.dip_deg, inputs.ore_width_m)
    if not Path(path).is_file():
        raise UserError(f"--geometry: {path} is not a file")
    try:
        return load_geometry(path)
    except GeometryError as exc:
        raise UserError(f"{path}: {exc}") from None


def forecast_command(scheme: str, geometry: Path | None, db: str | None, out: Path, *, draws: int, samples: int,
                     seed: int, echo=print) -> int:
    """``drawlab forecast``: compute, store and write one scheme's forecast; the exit status."""
    from pipeline import db as dbmod

    if draws < 2:
        raise UserError(f"--draws must be at least 2, got {draws}")
    if samples < 0:
        raise UserError(f"--samples must be 0 or more, got {samples}")
    if not 0 <= seed < 2**31:
        raise UserError(f"--seed must be between 0 and {2**31 - 1}, got {seed}")
    label = parse_label(scheme)
    engine = dbmod.make_engine(dbmod.resolve_url(db))
    try:
        dbmod.upgrade_to_head(engine)
        with Session(engine) as session:
            inputs = read_forecast_inputs(session, label)
            geom = load_geometry_option(geometry, inputs)
            fc = compute(inputs, geom, draws=draws, samples=samples, seed=seed)
            if bad := not_finite(fc):  # the model overflowed somewhere: say so, store nothing
                print(f"error: {label} on geometry {geom.name}: {bad}; nothing stored", file=sys.stderr)
                return 1
            store_forecast(session, inputs, geom, fc, samples=samples, seed=seed)
            session.commit()
            status, message = status_of(inputs, fc, samples)
        path = write_forecast_file(forecast_dataset(inputs, geom, fc), forecast_path(out, label, geom.name))
        dbmod.checkpoint(engine)
    finally:
        engine.dispose()
    u = inputs.length_unit
    e = fc.dilution_entry
    echo(f"{label} on geometry {geom.name} ({u}): ore area {fc.ore_area:.4g} {u}2; "
         f"dilution entry at Q = {e.drawn:.4g} {u}2 ({e.drawn * inputs.kg_per_drawn:.4g} kg)")
    if math.isfinite(fc.stop_drawn):
        echo(f"stop (waste fraction {fc.cutoff:g}) at Q = {fc.stop_drawn:.4g} {u}2 "
             f"({fc.stop_drawn * inputs.kg_per_drawn:.4g} kg): recovery {fc.recovery_at_stop:.3f}, "
             f"dilution {fc.dilution_at_stop:.3f}")
    echo(f"status {status}{': ' + message if message else ''}")
    echo(f"wrote {path}")
    return 0
