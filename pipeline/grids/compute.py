"""Theoretical fields of the two-zone model on a regular grid, as a CF xarray Dataset.

Pure (numpy and xarray, no database). ``compute_grid`` evaluates what a ``Scene`` asks
for and nothing else (layout: ``docs/grids.md``):

- per-level factors of ln Q0 once per level (``level_coefficients``), then a few flops
  per cell; the zone A rows take the single term (bitwise what ``logaddexp`` with a
  ``-inf`` partner returns), only zone B rows pay for ``logaddexp``;
- velocities only where ln Q0 <= the skip cutoff (``skip_cutoff``): cells beyond it lie
  outside every IEZ of the scene's draw heights and get the fill value (NaN);
- IEZ outlines only for (height, level) pairs with level <= height, reusing the grid's
  level factors.

``GridCounters`` records the work done, so tests count work instead of timing it.
Units: x, z, heights in the fit's length unit L; ln Q0 in ln(L**2); velocities per unit
draw rate in 1/L.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from pipeline import __version__
from pipeline.grids.scene import Scene
from pipeline.model.theory.discharge import LevelCoefficients, combine, level_coefficients
from pipeline.model.theory.iez import apex, log_apex_discharge, solve_offset_squared
from pipeline.model.theory.params import TwoZoneParams

SKIP_MARGIN = 1.0  # ln units: velocities are kept up to e times the largest apex discharge
ZONE_A, ZONE_B = np.int8(1), np.int8(2)
LENGTH_UNITS = ("mm", "cm", "dm", "m")  # the fit units; each is also its UDUNITS spelling
CONVENTIONS = "CF-1.8"
REFERENCES = ("Zhang, Tao & Zhu, \"A gravity flow model of fragmented rocks in longitudinal sublevel caving "
              "of inclined medium-thick ore bodies\"")
_LN_PI = np.log(np.pi)
_VELOCITIES = ("velocity_x", "velocity_z")


@dataclass
class GridCounters:
    """Work done by ``compute_grid`` (accumulates over calls).

    levels : levels whose ln Q0 factors were evaluated; zone_b_levels : of those, in zone B
    (where zone B code ran); cells : cells evaluated per variable name (``log_discharge``
    also when only the velocities' cutoff needs it); cells_skipped : cells whose velocities
    were not evaluated (beyond the cutoff); outline_pairs : (height, level) pairs solved
    for the IEZ outlines.
    """

    levels: int = 0
    zone_b_levels: int = 0
    cells: dict[str, int] = field(default_factory=dict)
    cells_skipped: int = 0
    outline_pairs: int = 0

    def count(self, name: str, n: int) -> None:
        self.cells[name] = self.cells.get(name, 0) + int(n)

    @property
    def nothing_computed(self) -> bool:
        return not (self.levels or self.cells or self.outline_pairs)


def skip_cutoff(params: TwoZoneParams, scene: Scene) -> float | None:
    """ln Q0 [ln L**2] beyond which derived variables are not evaluated (None: evaluate all).

    The scene's ``max_log_discharge`` if set, else the largest apex ln Q_F of its heights
    plus ``SKIP_MARGIN``: a cell with a larger ln Q0 lies outside every IEZ of the scene.
    """
    if scene.max_log_discharge is not None:
        return scene.max_log_discharge
    if scene.heights:
        return float(np.max(log_apex_discharge(np.asarray(scene.heights), params))) + SKIP_MARGIN
    return None


def grid_log_discharge(coeffs: LevelCoefficients, x: np.ndarray) -> np.ndarray:
    """ln Q0 [ln L**2] on levels (rows) x columns ``x`` [L]: ``combine``'s grid path.

    ``coeffs`` are 1-D over the levels; as columns they take ``combine``'s blocked, in-place
    route (zone B work only on zone B rows), the same values bit for bit as the formula.
    """
    return combine(LevelCoefficients(*(np.reshape(v, (-1, 1)) for v in coeffs)), np.asarray(x, float))


def _density_factors(coeffs: LevelCoefficients, z: np.ndarray, p: TwoZoneParams):
    """Per level: ln P = norm - k s**2 [ln 1/L] and dx/dz = slope0 + slope1 s [-] (Eqs. 1-6)."""
    ln_z = np.log(z)
    norm = -0.5 * (_LN_PI + np.log(p.beta) + p.alpha * ln_z)
    k = coeffs.k1.copy()  # 1/(beta z**alpha) in zone A
    slope0 = np.zeros_like(z)
    slope1 = p.alpha / (2.0 * z)
    b = coeffs.in_zone_b
    if b.any():
        norm[b] = -0.5 * (_LN_PI + np.log(p.beta1) + p.alpha1 * ln_z[b]) - np.log(p.f)
        k[b] = coeffs.k2[b]  # 1/(beta1 z**alpha1)
        slope0[b] = p.cot_dip
        slope1[b] = p.alpha1 / (2.0 * z[b])
    return norm, k, slope0, slope1


def grid_velocity(coeffs: LevelCoefficients, z: np.ndarray, x: np.ndarray, params: TwoZoneParams,
                  evaluate: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(v_x, v_z) per unit draw rate [1/L] on the grid; NaN where ``evaluate`` is False.

    v_z = -P, v_x = v_z dx/dz (``theory.velocity`` with q = 1), from per-level factors.
    """
    norm, k, slope0, slope1 = _density_factors(coeffs, z, params)
    shape = (z.size, x.size)
    if evaluate is None:
        rows, cols = np.arange(z.size)[:, None], np.arange(x.size)[None, :]
    else:
        cells = np.flatnonzero(evaluate)
        rows, cols = np.divmod(cells, x.size)
    s = x[cols] - coeffs.u[rows]
    with np.errstate(over="ignore", invalid="ignore"):  # far off the axis P underflows to 0
        v_z = np.square(s)
        v_z *= -k[rows]
        v_z += norm[rows]
        np.exp(v_z, out=v_z)
        np.negative(v_z, out=v_z)
        slope = slope1[rows] * s
        slope += slope0[rows]
        v_x = np.multiply(v_z, slope, out=slope)
    if evaluate is None:
        return v_x, v_z
    full_x, full_z = np.full(shape, np.nan), np.full(shape, np.nan)
    full_x.flat[cells], full_z.flat[cells] = v_x, v_z
    return full_x, full_z


def grid_iez(coeffs: LevelCoefficients, z: np.ndarray, heights: np.ndarray, params: TwoZoneParams):
    """IEZ boundaries (x_left, x_right) [L], shape (heights, levels), as ``iez_outline`` gives.

    Only pairs with level <= height are solved (the others are NaN); the level factors
    are the grid's. Returns the outlines and the number of pairs solved.
    """
    ln_target = log_apex_discharge(heights, params)
    h_index, z_index = np.nonzero(z[None, :] <= heights[:, None])
    sub = LevelCoefficients(*(v[z_index] for v in coeffs))
    half = np.sqrt(solve_offset_squared(sub, ln_target[h_index]))
    left, right = np.full((heights.size, z.size), np.nan), np.full((heights.size, z.size), np.nan)
    left[h_index, z_index] = sub.u - half
    right[h_index, z_index] = sub.u + half
    return left, right, h_index.size


def compute_grid(params: TwoZoneParams, scene: Scene, *, length_unit: str,
                 counters: GridCounters | None = None) -> xr.Dataset:
    """The scene's variables for the model ``params`` (lengths in ``length_unit``) as CF data.

    Variables not in ``scene.variables`` are not computed. ``counters`` (optional)
    accumulates the work done. See ``docs/grids.md`` for the layout.
    """
    if length_unit not in LENGTH_UNITS:
        raise ValueError(f"length_unit must be one of {', '.join(LENGTH_UNITS)}, got {length_unit!r}")
    if scene.length_unit not in (None, length_unit):
        raise ValueError(f"the scene is in {scene.length_unit}, the fit in {length_unit}")
    work = counters if counters is not None else GridCounters()
    wanted = set(scene.variables)
    x, z = scene.x, scene.z
    coeffs = level_coefficients(z, params)
    work.levels += z.size
    work.zone_b_levels += int(coeffs.in_zone_b.sum())
    data_vars = {}
    cutoff = skip_cutoff(params, scene) if wanted & set(_VELOCITIES) else None
    ln_q = None
    if "log_discharge" in wanted or cutoff is not None:
        ln_q = grid_log_discharge(coeffs, x)
        work.count("log_discharge", ln_q.size)
    if "log_discharge" in wanted:
        data_vars["log_discharge"] = (("z", "x"), ln_q, _log_discharge_attrs(length_unit))
    if "zone" in wanted:
        zone = np.where(coeffs.in_zone_b, ZONE_B, ZONE_A).astype(np.int8)
        data_vars["zone"] = (("z", "x"), np.repeat(zone[:, None], x.size, axis=1), _ZONE_ATTRS)
        work.count("zone", scene.cells)
    if wanted & set(_VELOCITIES):
        evaluate = None if cutoff is None else ln_q <= cutoff
        v_x, v_z = grid_velocity(coeffs, z, x, params, evaluate)
        n_done = scene.cells if evaluate is None else int(np.count_nonzero(evaluate))
        work.cells_skipped += scene.cells - n_done
        for name, values in (("velocity_x", v_x), ("velocity_z", v_z)):
            if name in wanted:
                data_vars[name] = (("z", "x"), values, _velocity_attrs(name, length_unit, cutoff))
                work.count(name, n_done)
    coords = {"x": ("x", x, _coord_attrs("x", length_unit)), "z": ("z", z, _coord_attrs("z", length_unit))}
    if "iez" in wanted:
        heights = np.asarray(scene.heights, dtype=float)
        left, right, pairs = grid_iez(coeffs, z, heights, params)
        work.outline_pairs += pairs
        coords["height_of_draw"] = ("height_of_draw", heights, _coord_attrs("height_of_draw", length_unit))
        for name, values in (("iez_x_left", left), ("iez_x_right", right)):
            data_vars[name] = (("height_of_draw", "z"), values, _iez_attrs(name, length_unit))
        data_vars["iez_apex_x"] = ("height_of_draw", apex(heights, params)[0], _iez_attrs("iez_apex_x", length_unit))
        data_vars["iez_apex_log_discharge"] = ("height_of_draw", log_apex_discharge(heights, params),
                                               _iez_attrs("iez_apex_log_discharge", length_unit))
    return xr.Dataset(data_vars, coords, attrs=global_attrs(params, length_unit, cutoff))


def add_experimental_iez(ds: xr.Dataset, height, z, x_left, x_right, *, length_unit: str) -> xr.Dataset:
    """``ds`` with experimental IEZ points [L] as variables on their own ``iez_point`` dimension."""
    values = {"exp_height": height, "exp_z": z, "exp_x_left": x_left, "exp_x_right": x_right}
    meanings = {"exp_height": "draw height of the experimental IEZ point",
                "exp_z": "level of the experimental IEZ point above the drawpoint",
                "exp_x_left": "left boundary of the experimental IEZ (pooled tests)",
                "exp_x_right": "right boundary of the experimental IEZ (pooled tests)"}
    new = {name: ("iez_point", np.asarray(v, dtype=float), {"long_name": meanings[name], "units": length_unit})
           for name, v in values.items()}
    return ds.assign(new)


def global_attrs(params: TwoZoneParams, length_unit: str, cutoff: float | None) -> dict:
    """CF global attributes and the model behind the grid (lengths in ``length_unit``)."""
    now = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    attrs = {
        "Conventions": CONVENTIONS,
        "title": f"Theoretical isolated extraction zone grid, two-zone stochastic-medium draw model, "
                 f"dip {params.dip_deg:g} degrees",
        "source": f"drawlab {__version__}: closed-form two-zone stochastic-medium draw model (pipeline.grids.compute)",
        "history": f"{now} computed by drawlab {__version__} pipeline.grids.compute.compute_grid",
        "references": REFERENCES,
        "comment": "x, z and heights in length_unit; log_discharge = ln(Q0 / 1 length_unit**2); "
                   "velocities per unit draw rate; see docs/grids.md",
        "length_unit": length_unit,
        "drawlab_version": __version__,
    }
    attrs.update({name: float(getattr(params, name))
                  for name in ("alpha", "beta", "alpha1", "beta1", "f", "z_l", "dip_deg")})
    if cutoff is not None:
        attrs["velocity_cutoff_log_discharge"] = float(cutoff)
    return attrs


_COORDS = {
    "x": dict(long_name="horizontal offset from the drawpoint axis, positive towards the inclined upper wall",
              axis="X"),
    "z": dict(long_name="height above the drawpoint", axis="Z", positive="up"),
    "height_of_draw": dict(long_name="draw height: height of the IEZ apex above the drawpoint"),
}
_ZONE_ATTRS = dict(long_name="flow zone: A free flow (z <= z_l), B bent by the inclined upper wall (z > z_l)",
                   flag_values=np.array([ZONE_A, ZONE_B], dtype=np.int8),
                   flag_meanings="zone_A_free_flow zone_B_wall_influenced")


def _coord_attrs(name: str, unit: str) -> dict:
    return {**_COORDS[name], "units": unit}


def _log_discharge_attrs(unit: str) -> dict:
    return dict(long_name="natural logarithm of the discharged quantity Q0: drawn area at which a particle "
                          "starting here reaches the drawpoint", units=f"ln(re 1 {unit}2)",
                comment=f"ln(Q0 / 1 {unit}2), Q0 per unit model thickness; equals "
                        "pipeline.model.theory.log_discharge bit for bit")


def _velocity_attrs(name: str, unit: str, cutoff: float | None) -> dict:
    axis = "horizontal" if name == "velocity_x" else "vertical"
    skip = ("evaluated everywhere" if cutoff is None else
            f"not evaluated (fill value NaN) where log_discharge > {cutoff!r}: those cells lie outside every "
            "IEZ of height_of_draw (largest apex ln Q_F plus a margin) or beyond the scene's cutoff")
    return dict(long_name=f"{axis} particle velocity per unit draw rate (v / q, q the drawn area per unit time)",
                units=f"{unit}-1", comment=skip)


def _iez_attrs(name: str, unit: str) -> dict:
    meaning = {"iez_x_left": "left boundary of the theoretical IEZ at each level",
               "iez_x_right": "right boundary of the theoretical IEZ at each level",
               "iez_apex_x": "horizontal position of the IEZ apex (on the flow axis at z = height_of_draw)",
               "iez_apex_log_discharge": "natural logarithm of the discharged quantity Q_F of the IEZ apex"}[name]
    if name == "iez_apex_log_discharge":
        return dict(long_name=meaning, units=f"ln(re 1 {unit}2)")
    attrs = dict(long_name=meaning, units=unit)
    if name in ("iez_x_left", "iez_x_right"):
        attrs["comment"] = "fill value NaN at levels above the draw height; on the outline ln Q0 = ln Q_F"
    return attrs
