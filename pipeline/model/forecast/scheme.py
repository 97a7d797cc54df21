"""A scheme's forecast from its default fit: what it is made from, the curves, its status.

``ForecastInputs`` holds a stored default fit as the forecast needs it (read by
``pipeline.store.forecasts``); ``compute`` runs ``pipeline.model.forecast.curve.forecast``
on an ore geometry; ``warnings_of`` checks the geometry against the fit
(``pipeline.model.forecast.plausibility``); ``status_of`` says how far to trust the result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.model.forecast.curve import Forecast, forecast
from pipeline.model.forecast.defaults import default_geometry
from pipeline.model.forecast.geometry import OreGeometry
from pipeline.model.forecast.plausibility import ModelExtent, geometry_warnings
from pipeline.model.theory import TwoZoneParams

COVARIANCE_NOTE = ("diagonal on the log scale from the stored 95 % intervals (the fit's correlations are not "
                   "stored; the alpha1-beta1 trade-off is left out)")


CORRELATED_NOTE = ("log-scale standard errors from the stored 95 % intervals, correlations of the observed "
                   "information at the stored estimates (recomputed from the markers)")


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
    model_extent: ModelExtent | None = None  # the box of the scheme's markers [length_unit]; None: unknown


def compute(inputs: ForecastInputs, geometry: OreGeometry, *, draws: int, samples: int, seed: int) -> Forecast:
    """The forecast of ``inputs``' default fit on ``geometry`` (converted to the fit unit)."""
    return forecast(geometry.in_unit(inputs.length_unit), inputs.params, draws=draws, log_cov=inputs.log_cov,
                    samples=samples if inputs.log_cov is not None else 0, seed=seed, cutoff=geometry.cutoff,
                    ore_grade=geometry.ore_grade, waste_grade=geometry.waste_grade)


def warnings_of(inputs: ForecastInputs, geometry: OreGeometry, fc: Forecast) -> list[str]:
    """The geometry's plausibility warnings for this fit (docs/forecast.md, "Warnings").

    The scheme's own default band has no area check: its numbers are drawlab's (the scheme's
    width, the lab layout's height), not a file's whose unit may have slipped.
    """
    own_default = geometry.sha256 == default_geometry(inputs.dip_deg, inputs.ore_width_m).sha256
    return geometry_warnings(fc, geometry.in_unit(inputs.length_unit), inputs.length_unit, geometry.length_unit,
                             None if own_default else inputs.model_extent)


def status_of(inputs: ForecastInputs, fc: Forecast, samples: int, warnings: list[str] | tuple = ()) -> tuple[str, str]:
    """``ok`` or ``suspect`` (the fit is not ok, no bands, or the geometry raised ``warnings``) and the notes."""
    notes, status = [], "ok"
    if warnings:
        status = "suspect"
        notes.append(f"{len(warnings)} geometry warning{'s' if len(warnings) > 1 else ''} (see warnings)")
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
