"""DEM draw tests (``pipeline.labfiles.dem``) as test folders of the lab's format (docs/format.md).

``simulate_dem_batch`` runs the heap test (or takes a given angle of repose) and every
repetition of one set-up, and writes each as a test folder: test.toml, markers.csv,
draws.csv and the raw result ``dem_raw.nc`` (netCDF, CF-style attributes; drawlab's ingest
reads the three lab files only). Each folder is written under a hidden temporary name in
the batch folder and renamed into place when whole, so Ctrl-C (or any failure) leaves
complete folders or none: never half of one. Files are rendered with fixed formatting and
nothing depends on the clock, so the same settings and seed give the same bytes.

The mapping from the simulation to a lab test (docs/dem.md):

- Lengths: the simulation's unit d (mean grain diameter) is ``LabMapping.grain_size`` in
  ``length_unit`` (5 mm by default). x0 from the drawpoint's centre line, z0 above the floor.
- Markers: the points of a grid (levels every ``level_spacing`` from ``first_level``,
  markers every ``marker_spacing`` along a level, x = 0 on a grid line) inside the bed, at
  least ``wall_clearance_d`` from the walls and ``top_clearance_d`` below the surface; each
  point's marker is the grain whose centre is nearest to it, within ``marker_reach_d``
  (otherwise the point has no marker). The recorded position is that grain's centre
  before the drawpoint opened (a lab marker is a particle placed at a grid point).
- Draw steps: a fixed number of grains (``grains_per_step``) in exit order; a last partial
  step is kept when it holds at least half a step, else it joins the step before (every
  grain that came out counts). A marker's step is the step its grain came out in.
- Mass of a step: drawlab turns a mass into a drawn area of the bulk material,
  Q = mass / (bulk density x model thickness). The drawn grains' solid area A_s (sum of
  pi D^2/4) is a bulk area A_s / phi, phi the solid area fraction of the settled bed
  (measured in the simulation), so mass = (A_s / phi) x thickness x bulk density and
  drawlab's Q is exactly the bulk area drawn in the simulation.
- ore_width: with a hanging wall, its horizontal distance from the footwall; without one,
  the floor's width from the side wall to the footwall's foot (what bounds the flow).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
from dataclasses import asdict, dataclass, replace
from datetime import date
from pathlib import Path

import numpy as np

from pipeline.core.errors import UserError
from pipeline.core.names import scheme_label
from pipeline.core.units import LENGTH_UNITS_M
from pipeline.labfiles import dem
from pipeline.labfiles.simulated import ExistingTestFolder, toml_value

OPERATOR = "drawlab simulate --engine dem"
RAW_FILE = "dem_raw.nc"
GRAVITY_M_S2 = 9.81  # to state exit times in seconds of the scaled model


@dataclass(frozen=True)
class LabMapping:
    """How a simulated bed becomes a lab test; lengths in ``length_unit``."""

    length_unit: str = "mm"
    grain_size: float = 5.0  # d, the mean grain diameter
    level_spacing: float = 50.0
    first_level: float | None = None  # None: half the level spacing
    marker_spacing: float = 15.0
    top_clearance_d: float = 1.5  # no marker level within this of the bed's surface [d]
    wall_clearance_d: float = 0.75  # no marker point within this of a wall [d]
    marker_reach_d: float = 0.75  # a point's marker is the nearest grain within this [d]
    grains_per_step: int = 25
    bulk_density_kg_m3: float = 1841.0
    model_thickness: float = 300.0
    scale: float = 25.0
    repose_angle_deg: float = 23.0
    repose_source: str = "given"  # or how the heap test was run

    @property
    def digits(self) -> int:
        """Decimals of the lengths written: a resolution of at most 0.02 d."""
        return max(1, math.ceil(-math.log10(0.02 * self.grain_size)))

    def length(self, value_d: float) -> float:
        """A length in d as written in the files (length_unit, rounded)."""
        return round(value_d * self.grain_size, self.digits)


# --- the test's keys --------------------------------------------------------------------


def _walls(s: dict) -> dict:
    """Footwall foot x_f, hanging wall foot (or None), side wall x, cot(dip), in d."""
    dip = float(s["dip_deg"])
    cot = 1.0 / math.tan(math.radians(dip)) if dip < 90 else 0.0
    xf = 0.5 * s["drawpoint_width"] + s["footwall_offset"]
    hanging = None if s["ore_width"] is None else xf - s["ore_width"]
    return {"xf": xf, "hanging": hanging, "side": -s["left_extent"], "cot": cot}


def test_id(settings: dem.DrawSettings | dict, m: LabMapping, repetition: int) -> str:
    s = asdict(settings) if isinstance(settings, dem.DrawSettings) else settings
    w = _walls(s)
    width_d = s["ore_width"] if s["ore_width"] is not None else w["xf"] - w["side"]
    width_m = m.length(width_d) * LENGTH_UNITS_M[m.length_unit]
    return f"{scheme_label(float(s['dip_deg']), width_m)}-DEM-R{repetition}"


def _flat(prefix: str, value) -> list[tuple[str, object]]:
    if isinstance(value, dict):
        return [kv for k, v in value.items() for kv in _flat(f"{prefix}{k}.", v)]
    return [(prefix[:-1], value)]


def _setting_text(value) -> str:
    if value is None:
        return "none"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def notes(result: dem.DrawResult, m: LabMapping) -> str:
    """One line: what made the test, and every engine setting, the seed and the LAMMPS version."""
    s = result.settings
    settings = "; ".join(f"{k}={_setting_text(v)}" for k, v in _flat("", s))
    return (f"DEM twin: {OPERATOR} on LAMMPS {result.lammps_version} (GRANULAR), 2-D discs; "
            f"{result.ids.size} grains {s['material']['d_min']:g}-{s['material']['d_max']:g} d, "
            f"d = {m.grain_size:g} {m.length_unit}, seed {s['seed']}; repose angle {m.repose_angle_deg:.1f} deg "
            f"({m.repose_source}); {m.grains_per_step} grains a step; packing {result.packing_fraction:.4f}; "
            f"overlap max {100 * result.max_overlap_settled:.2f} % d settled, "
            f"{100 * result.max_overlap_draw:.2f} % d drawing; "
            f"stop: {result.stop_reason} ({result.exit_id.size} drawn); settled: {'yes' if result.settled else 'no'}; "
            f"settings (lengths in d, times in sqrt(d/g)): {settings}")


def test_meta(result: dem.DrawResult, m: LabMapping, repetition: int) -> dict:
    s = result.settings
    w = _walls(s)
    H = float(s["fill_height"])
    width_d = s["ore_width"] if s["ore_width"] is not None else w["xf"] - w["side"]
    x_min = w["hanging"] if w["hanging"] is not None else w["side"]
    meta = {
        "test_id": test_id(s, m, repetition),
        "dip_deg": float(s["dip_deg"]),
        "ore_width": m.length(width_d),
        "repetition": repetition,
        "length_unit": m.length_unit,
        "mass_unit": "kg",
        "bulk_density_kg_m3": m.bulk_density_kg_m3,
        "model_thickness": m.model_thickness,
        "repose_angle_deg": round(m.repose_angle_deg, 1),
        "scale": m.scale,
        "date": engine_date(result.lammps_version),
        "drawpoint_width": m.length(s["drawpoint_width"]),
        "model_x_min": m.length(x_min),
        "model_x_max": m.length(w["xf"] + H * w["cot"]),
        "model_height": m.length(H),
    }
    meta["footwall_x0"] = m.length(w["xf"])  # the x of each wall line at the drawpoint's level
    if w["hanging"] is not None:
        meta["hanging_wall_x0"] = m.length(w["hanging"])
    meta["operator"] = OPERATOR
    meta["notes"] = notes(result, m)
    return meta


def engine_date(version: int) -> date:
    """The test's date: the LAMMPS version's (YYYYMMDD), so that nothing depends on the clock."""
    try:
        return date(version // 10000, version // 100 % 100, version % 100)
    except ValueError:
        return date(2000, 1, 1)


# --- markers and steps ------------------------------------------------------------------


def _container_distance(x, y, segments) -> np.ndarray:
    d = np.full(np.shape(x), np.inf)
    for x0, y0, x1, y1 in segments:
        length = math.hypot(x1 - x0, y1 - y0)
        nx, ny = -(y1 - y0) / length, (x1 - x0) / length
        d = np.minimum(d, (x - x0) * nx + (y - y0) * ny)
    return d


def markers(result: dem.DrawResult, m: LabMapping):
    """(marker ids, grain ids, x0 [d], z0 [d]) of the marker grid."""
    H = float(result.settings["fill_height"])
    lv = m.level_spacing / m.grain_size
    sp = m.marker_spacing / m.grain_size
    first = (m.first_level if m.first_level is not None else 0.5 * m.level_spacing) / m.grain_size
    levels = np.arange(first, H - m.top_clearance_d + 1e-9, lv)
    seg = result.wall_segments
    x_lo, x_hi = float(np.min(seg[:, [0, 2]])), float(np.max(seg[:, [0, 2]]))
    cols = np.arange(math.floor(x_lo / sp), math.ceil(x_hi / sp) + 1)
    mid, gid, mx, mz = [], [], [], []
    used = set()
    for i, zl in enumerate(levels):
        for j, c in enumerate(cols):
            px, pz = c * sp, zl
            if _container_distance(px, pz, seg) < m.wall_clearance_d:
                continue
            dist = np.hypot(result.x0 - px, result.y0 - pz)
            k = int(np.argmin(dist))
            if dist[k] > m.marker_reach_d or int(result.ids[k]) in used:
                continue
            used.add(int(result.ids[k]))
            mid.append(f"L{i + 1:02d}-M{j + 1:03d}")
            gid.append(int(result.ids[k]))
            mx.append(float(result.x0[k]))
            mz.append(float(result.y0[k]))
    return mid, np.array(gid, np.int64), np.array(mx), np.array(mz)


def draw_steps(result: dem.DrawResult, m: LabMapping):
    """Each drawn grain's step ({grain id: step}), each step's solid area [d^2] and grain count."""
    n = result.exit_id.size
    g = m.grains_per_step
    k = np.arange(n) // g
    n_full, rest = divmod(n, g)
    if rest and rest < g / 2 and n_full > 0:
        k[k == n_full] = n_full - 1
    diam = dict(zip(result.ids.tolist(), result.diameter.tolist()))
    area = np.array([math.pi / 4 * diam[int(i)] ** 2 for i in result.exit_id])
    n_steps = int(k.max()) + 1 if n else 0
    step_area = np.bincount(k, weights=area, minlength=n_steps)
    step_count = np.bincount(k, minlength=n_steps)
    return dict(zip(result.exit_id.tolist(), (k + 1).tolist())), step_area, step_count


def kg_per_solid_area(result: dem.DrawResult, m: LabMapping) -> float:
    """Mass [kg] of a drawn solid area of 1 d^2 (see the module doc)."""
    d_m = m.grain_size * LENGTH_UNITS_M[m.length_unit]
    thickness_m = m.model_thickness * LENGTH_UNITS_M[m.length_unit]
    return d_m**2 / result.packing_fraction * thickness_m * m.bulk_density_kg_m3


def render(result: dem.DrawResult, m: LabMapping, repetition: int) -> dict[str, str]:
    """The three lab files of the test folder, as text."""
    meta = test_meta(result, m, repetition)
    step_of, step_area, step_count = draw_steps(result, m)
    if step_area.size == 0:
        raise ValueError("no grain was drawn: a test needs at least one draw step")
    mid, gid, mx, mz = markers(result, m)
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["marker_id", "x0", "z0", "step", "grain_id"])
    f = f"{{:.{m.digits}f}}"
    for i, g, x, z in zip(mid, gid, mx, mz):
        st = step_of.get(int(g))
        w.writerow([i, f.format(x * m.grain_size), f.format(z * m.grain_size), "" if st is None else str(st),
                    str(int(g))])
    kg = kg_per_solid_area(result, m)
    draws = "step,mass,grains\n" + "".join(
        f"{k},{a * kg:.6g},{c}\n" for k, (a, c) in enumerate(zip(step_area, step_count), start=1))
    toml = "".join(f"{k} = {toml_value(v)}\n" for k, v in meta.items())
    return {"test.toml": toml, "markers.csv": out.getvalue(), "draws.csv": draws}


# --- the raw result as netCDF -----------------------------------------------------------


def raw_dataset(result: dem.DrawResult, m: LabMapping, repetition: int):
    """The raw result as an xarray Dataset: the settled packing (every grain's id, diameter
    and position before the drawpoint opened), the exit order (ids, times), the walls;
    lengths in length_unit, CF-style attributes."""
    import xarray as xr

    u, d = m.length_unit, m.grain_size
    t_s = math.sqrt(d * LENGTH_UNITS_M[u] / GRAVITY_M_S2)  # the time unit sqrt(d/g) in seconds
    seg = np.asarray(result.wall_segments, float).reshape(-1, 4)
    wg = np.asarray(result.wall_grains, float).reshape(-1, 3)
    s = result.settings

    def var(dims, values, long_name, units=None, **attrs):
        a = {"long_name": long_name, **({"units": units} if units else {}), **attrs}
        return (dims, values, a)

    ds = xr.Dataset(
        {
            "diameter": var("grain", result.diameter * d, "grain diameter", u),
            "x0": var("grain", result.x0 * d, "grain centre before the drawpoint opened: x from the drawpoint's "
                      "centre line (footwall side positive)", u),
            "z0": var("grain", result.y0 * d, "grain centre before the drawpoint opened: height above the floor", u),
            "exit_grain_id": var("exit", result.exit_id.astype(np.int64), "id of the grain that left the model, "
                                 "in exit order (grain_id of the grain dimension)"),
            "exit_time": var("exit", result.exit_time * t_s, "time since the drawpoint opened at the check that found "
                             "the grain out", "s", comment=f"time unit sqrt(d/g) = {t_s:.6g} s with g = "
                             f"{GRAVITY_M_S2} m s-2; the check interval is {s['check_interval']:g} sqrt(d/g)"),
            "exit_step": var("exit", result.exit_step.astype(np.int64), "LAMMPS time step of that check", "1"),
            "wall_x_start": var("wall", seg[:, 0] * d, "wall segment start x", u),
            "wall_z_start": var("wall", seg[:, 1] * d, "wall segment start z", u),
            "wall_x_end": var("wall", seg[:, 2] * d, "wall segment end x", u),
            "wall_z_end": var("wall", seg[:, 3] * d, "wall segment end z", u),
            "wall_name": var("wall", np.array(result.wall_names, dtype=object), "wall segment (material on its "
                             "left from start to end)"),
            "wall_grain_x": var("wall_grain", wg[:, 0] * d, "frozen wall grain centre x", u),
            "wall_grain_z": var("wall_grain", wg[:, 1] * d, "frozen wall grain centre z", u),
            "wall_grain_diameter": var("wall_grain", wg[:, 2] * d, "frozen wall grain diameter", u),
        },
        coords={"grain_id": ("grain", result.ids.astype(np.int64), {"long_name": "LAMMPS atom id of the grain"})},
        attrs={
            "Conventions": "CF-1.10",
            "title": f"DEM isolated draw test {test_id(s, m, repetition)}: raw result",
            "source": f"LAMMPS {result.lammps_version} (GRANULAR package) through {OPERATOR}",
            "history": f"{OPERATOR}: settle, level, settle, open the drawpoint, draw by gravity",
            "comment": "the lab files beside this one (test.toml, markers.csv, draws.csv) are derived from it; "
                       "docs/dem.md describes the model",
            "lammps_version": int(result.lammps_version),
            "length_unit": u,
            "grain_size": float(d),
            "repetition": int(repetition),
            "seed": int(s["seed"]),
            "settings_json": json.dumps(s, sort_keys=True),
            "time_step": float(result.dt),
            "contact_time": float(result.contact_time),
            "packing_fraction": float(result.packing_fraction),
            "max_overlap_settled": float(result.max_overlap_settled),
            "mean_overlap_settled": float(result.mean_overlap_settled),
            "max_overlap_draw": float(result.max_overlap_draw),
            "stop_reason": result.stop_reason,
            "settled": int(result.settled),
            "repose_angle_deg": float(m.repose_angle_deg),
            "repose_source": m.repose_source,
        },
    )
    return ds


def raw_encoding(ds) -> dict:
    """No fill values (nothing is missing), so the file holds just the numbers."""
    return {name: {"_FillValue": None} for name in [*ds.data_vars, *ds.coords] if ds[name].dtype != object}


def write_raw(path: Path, result: dem.DrawResult, m: LabMapping, repetition: int) -> Path:
    ds = raw_dataset(result, m, repetition)
    ds.to_netcdf(path, engine="netcdf4", format="NETCDF4", encoding=raw_encoding(ds))
    return path


def read_raw(path: Path):
    """The raw result of a DEM test folder (its ``dem_raw.nc`` or the file itself), loaded."""
    import xarray as xr

    path = Path(path)
    if path.is_dir():
        path = path / RAW_FILE
    with xr.open_dataset(path, engine="netcdf4") as ds:
        return ds.load()


# --- writing folders --------------------------------------------------------------------


def _partial_name(final: Path, what: str) -> Path:
    return final.with_name(f".{final.name}.{what}-{os.getpid()}")


def write_test(out: Path, result: dem.DrawResult, m: LabMapping, repetition: int, overwrite: bool = False) -> Path:
    """Write one test folder under ``out``: whole or not at all (a hidden temporary folder
    renamed into place). An existing folder is replaced only when ``overwrite``."""
    files = render(result, m, repetition)
    final = Path(out) / test_id(result.settings, m, repetition)
    if final.exists() and not overwrite:
        raise ExistingTestFolder(f"test folder {final} already exists; nothing was written for it "
                                 "(give --overwrite to replace it, or choose another folder)")
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp, old = _partial_name(final, "partial"), _partial_name(final, "old")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir()
        for name, text in files.items():
            (tmp / name).write_text(text, encoding="utf-8", newline="")
        write_raw(tmp / RAW_FILE, result, m, repetition)
        if final.exists():
            os.replace(final, old)
        os.replace(tmp, final)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(old, ignore_errors=True)
    return final


@dataclass
class DemBatch:
    """What ``simulate_dem_batch`` did."""

    folders: list[Path]
    results: list[dem.DrawResult]
    heap: dem.HeapResult | None
    mapping: LabMapping


def repetition_settings(base: dem.DrawSettings, repetition: int) -> dem.DrawSettings:
    """Repetition r of a set-up: the same settings with seed + r - 1."""
    return replace(base, seed=base.seed + repetition - 1)


def planned_folders(out: Path, base: dem.DrawSettings, m: LabMapping, repetitions: int) -> list[Path]:
    return [Path(out) / test_id(repetition_settings(base, r), m, r) for r in range(1, repetitions + 1)]


def simulate_dem_batch(out: Path, base: dem.DrawSettings, m: LabMapping, repetitions: int = 3, *,
                       heap: dem.HeapSettings | None = None, overwrite: bool = False, progress=None,
                       on_written=None) -> DemBatch:
    """Run the heap test (``heap`` given: its angle goes into every test.toml; else
    ``m.repose_angle_deg`` stands) and ``repetitions`` draws of ``base`` (seeds base.seed,
    base.seed + 1, ...), writing each test folder under ``out`` as soon as it is simulated.

    Raises ``ExistingTestFolder`` before running anything when one of the folders exists
    (unless ``overwrite``), and DemUnavailable when LAMMPS cannot be loaded. Ctrl-C
    (KeyboardInterrupt) propagates; the folders written before it are whole, none is half.
    ``progress(label, phase, done, total)``; ``on_written(folder, result)`` after each test.
    """
    if not overwrite:
        for folder in planned_folders(out, base, m, repetitions):
            if folder.exists():
                raise ExistingTestFolder(f"test folder {folder} already exists; nothing was written (give "
                                         "--overwrite to replace it, or choose another folder)")
    dem.lammps_version()  # LAMMPS, MPI and GRANULAR are there, before any work
    heap_result = None
    if heap is not None:
        heap_result = dem.heap_test(heap, (lambda *a: progress("heap test", *a)) if progress else None)
        m = replace(m, repose_angle_deg=heap_result.angle_deg,
                    repose_source=f"heap test of the same grains: orifice {heap.orifice_height:g} d above a rough "
                                  f"floor, seed {heap.seed}, flanks {heap_result.left_deg:.1f} and "
                                  f"{heap_result.right_deg:.1f} deg")
    if not base.dip_deg > m.repose_angle_deg:
        raise UserError(f"--dip: {base.dip_deg:g} deg is not above the grains' angle of repose "
                        f"({m.repose_angle_deg:.1f} deg): the lab format refuses such a test")
    folders, results = [], []
    for r in range(1, repetitions + 1):
        s = repetition_settings(base, r)
        label = test_id(s, m, r)
        result = dem.simulate_draw(s, (lambda *a, _l=label: progress(_l, *a)) if progress else None)
        if result.exit_id.size == 0:
            raise UserError(f"{label}: no grain came out of the drawpoint ({result.stop_reason}); "
                                     "widen --drawpoint-width")
        folders.append(write_test(out, result, m, r, overwrite=overwrite))
        results.append(result)
        if on_written:
            on_written(folders[-1], result)
    return DemBatch(folders, results, heap_result, m)
