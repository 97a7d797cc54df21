"""Synthetic isolated draw tests in the lab's format, from known model parameters.

The simulator stands in for the physical model: markers on a grid, each with the
discharged quantity of the two-zone model times log-normal scatter, drawn in weighed
steps of scattered mass; markers beyond the final draw stay undrawn. Everything is
seeded, and files are written with fixed formatting, so a run is reproducible byte for
byte. ``sample_data/README.md`` states the assumptions behind the bundled batch.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field, replace
from datetime import date, timedelta
from pathlib import Path

import numpy as np

from pipeline.theory import TwoZoneParams, log_apex_discharge, log_discharge

LENGTH_UNITS_M = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0}


@dataclass(frozen=True)
class Layout:
    """Marker grid and draw schedule of a simulated test (lengths in mm, masses in kg)."""

    level_spacing_mm: float = 50.0
    n_levels: int = 12
    row_spacing_mm: float = 15.0
    markers_per_side: int = 30  # a level holds 2 * markers_per_side + 1 markers
    final_height_mm: float = 550.0  # the draw stops when this height's apex is drawn
    step_mass_kg: float = 2.0
    step_mass_cv: float = 0.05  # log-normal scatter of each step's mass
    sigma: float = 0.12  # log-normal scatter of each marker's discharged quantity
    bulk_density_kg_m3: float = 1841.0  # magnetite ore of the paper's model, §2.1
    model_thickness_mm: float = 300.0
    repose_angle_deg: float = 33.4  # paper, §2.1
    scale: int = 25  # paper, §2.1


@dataclass(frozen=True)
class SchemeSpec:
    """One dip and width scheme with the true parameters (lengths in ``param_unit``)."""

    dip_deg: float
    ore_width_mm: float
    params: TwoZoneParams
    param_unit: str = "dm"
    record_z_demarcation: bool = True

    def scheme_code(self) -> str:
        return f"D{self.dip_deg:g}-W{self.ore_width_mm / 10:g}"


@dataclass
class SimulatedTest:
    """One simulated test: metadata (test.toml keys), markers and draw steps."""

    meta: dict
    marker_id: list[str]
    x0_mm: np.ndarray
    z0_mm: np.ndarray
    step: np.ndarray  # int, 0 where never drawn
    mass_kg: np.ndarray  # per step
    true_ln_mass_kg: np.ndarray | None = field(repr=False, default=None)  # model, before scatter
    observed_ln_mass_kg: np.ndarray | None = field(repr=False, default=None)  # with scatter


def table1_schemes() -> list[SchemeSpec]:
    """The six schemes of the paper's Table 1, its parameters read in decimetres.

    The paper gives no z_L; ours follow the trend its authors report (z_L falls as ore
    width or dip decreases). The 45 degree scheme records no z_demarcation, so the
    analysis has to estimate it.
    """
    rows = [  # dip, width cm, alpha, beta, alpha1, beta1, f (Table 1), z_L dm (ours)
        (55, 40, 1.427, 0.663, 0.420, 1.027, 3.40, 2.5),
        (55, 32, 1.039, 2.494, 0.481, 0.982, 3.59, 2.2),
        (55, 24, 1.151, 1.523, 0.326, 0.974, 3.51, 1.9),
        (55, 16, 0.685, 5.761, 0.234, 0.955, 3.02, 1.6),
        (50, 40, 1.418, 0.683, 0.479, 0.969, 2.64, 2.3),
        (45, 40, 1.334, 0.960, 0.468, 0.864, 2.92, 2.1),
    ]
    return [
        SchemeSpec(
            dip_deg=float(d),
            ore_width_mm=10.0 * w,
            params=TwoZoneParams(a, b, a1, b1, f, zl, float(d)),
            record_z_demarcation=(d != 45),
        )
        for d, w, a, b, a1, b1, f, zl in rows
    ]


def ln_kg_per_area(layout: Layout, unit: str) -> float:
    """ln of the mass [kg] of one ``unit``**2 of area: Q [m**2] * density * the model's thickness [m]."""
    return float(np.log(LENGTH_UNITS_M[unit] ** 2 * layout.bulk_density_kg_m3 * layout.model_thickness_mm * 1e-3))


def draw_steps(final_mass: float, observed_ln_mass, layout: Layout, rng: np.random.Generator):
    """Step masses [kg] (scattered, to the gram) until ``final_mass`` is drawn, and each
    marker's step: the first whose cumulative mass reaches its discharge, 0 for never."""
    n_steps = int(np.ceil(final_mass / layout.step_mass_kg * 1.2)) + 10
    masses = np.round(layout.step_mass_kg * np.exp(layout.step_mass_cv * rng.standard_normal(n_steps)), 3)
    cumulative = np.cumsum(masses)
    n_steps = int(np.searchsorted(cumulative, final_mass) + 1)
    masses, cumulative = masses[:n_steps], cumulative[:n_steps]
    step = np.searchsorted(cumulative, np.exp(observed_ln_mass)) + 1
    step[step > n_steps] = 0
    return masses, step


def simulate_test(spec: SchemeSpec, repetition: int, layout: Layout, rng: np.random.Generator,
                  test_date: date = date(2018, 5, 14)) -> SimulatedTest:
    """Simulate one repetition of a scheme (pure: all randomness comes from ``rng``)."""
    unit_mm = LENGTH_UNITS_M[spec.param_unit] / 1e-3  # mm per parameter length unit
    p = spec.params
    levels = layout.level_spacing_mm * np.arange(1, layout.n_levels + 1)
    k = np.arange(-layout.markers_per_side, layout.markers_per_side + 1)
    # each level's row is centred on the flow axis, snapped to the row spacing
    centre = np.where(levels > p.z_l * unit_mm, (levels - p.z_l * unit_mm) * p.cot_dip, 0.0)
    centre = np.round(centre / layout.row_spacing_mm) * layout.row_spacing_mm
    x0 = (centre[:, None] + layout.row_spacing_mm * k[None, :]).ravel()
    z0 = np.repeat(levels, k.size)
    ids = [f"L{i + 1:02d}-M{j + 1:02d}" for i in range(levels.size) for j in range(k.size)]

    ln_to_kg = ln_kg_per_area(layout, spec.param_unit)
    true_ln_mass = log_discharge(x0 / unit_mm, z0 / unit_mm, p) + ln_to_kg
    observed_ln_mass = true_ln_mass + layout.sigma * rng.standard_normal(x0.size)
    final_mass = float(np.exp(log_apex_discharge(layout.final_height_mm / unit_mm, p) + ln_to_kg))
    masses, step = draw_steps(final_mass, observed_ln_mass, layout, rng)

    z_l_mm = p.z_l * unit_mm
    meta = {
        "test_id": f"{spec.scheme_code()}-R{repetition}",
        "dip_deg": spec.dip_deg,
        "ore_width": spec.ore_width_mm,
        "repetition": repetition,
        "length_unit": "mm",
        "mass_unit": "kg",
        "bulk_density_kg_m3": layout.bulk_density_kg_m3,
        "model_thickness": layout.model_thickness_mm,
        "repose_angle_deg": layout.repose_angle_deg,
        "scale": layout.scale,
        "date": test_date,
    }
    if spec.record_z_demarcation:
        meta["z_demarcation"] = round(z_l_mm, 1)
    meta["operator"] = "drawlab simulate"
    meta["notes"] = (f"synthetic: sigma={layout.sigma:g}, parameters in {spec.param_unit}, "
                     f"z_L={z_l_mm:g} mm")
    return SimulatedTest(meta, ids, x0, z0, step, masses, true_ln_mass, observed_ln_mass)


def _toml_value(value) -> str:
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (date, int)):
        return str(value)
    return repr(float(value))


def render_files(test: SimulatedTest) -> dict[str, str]:
    """The three files of a test folder, as text with fixed formatting."""
    toml = "".join(f"{key} = {_toml_value(value)}\n" for key, value in test.meta.items())
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["marker_id", "x0", "z0", "step"])
    for mid, x, z, s in zip(test.marker_id, test.x0_mm, test.z0_mm, test.step):
        writer.writerow([mid, f"{x:.1f}", f"{z:.1f}", str(int(s)) if s else ""])
    markers = out.getvalue()
    draws = "step,mass\n" + "".join(f"{i},{m:.3f}\n" for i, m in enumerate(test.mass_kg, start=1))
    return {"test.toml": toml, "markers.csv": markers, "draws.csv": draws}


def write_test(folder: Path, test: SimulatedTest) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in render_files(test).items():
        (folder / name).write_text(text, encoding="utf-8", newline="")
    return folder


class ExistingTestFolder(FileExistsError):
    """A test folder the batch would write already exists (and overwriting was not asked)."""


def simulate_batch(out: Path, schemes: list[SchemeSpec], repetitions: int = 3, seed: int = 2018,
                   layout: Layout = Layout(), overwrite: bool = False) -> list[Path]:
    """Write ``repetitions`` tests of every scheme under ``out`` plus ``TRUTH.csv``.

    Each test draws from its own stream ``default_rng([seed, scheme index, repetition])``,
    so adding schemes or repetitions leaves the others unchanged. Raises
    ``ExistingTestFolder`` before writing anything when one of the test folders exists,
    unless ``overwrite``.
    """
    tests = []
    for i, spec in enumerate(schemes):
        for rep in range(1, repetitions + 1):
            rng = np.random.default_rng([seed, i, rep])
            tests.append(simulate_test(spec, rep, layout, rng, date(2018, 5, 14) + timedelta(days=3 * len(tests))))
    if not overwrite:
        for test in tests:
            if (out / test.meta["test_id"]).exists():
                raise ExistingTestFolder(f"test folder {out / test.meta['test_id']} already exists; nothing was "
                                         "written (give --overwrite to replace it, or choose another folder)")
    out.mkdir(parents=True, exist_ok=True)
    folders = [write_test(out / test.meta["test_id"], test) for test in tests]
    truth = "dip_deg,ore_width_mm,param_unit,alpha,beta,alpha1,beta1,f,z_l\n" + "".join(
        f"{s.dip_deg:g},{s.ore_width_mm:g},{s.param_unit},{s.params.alpha!r},{s.params.beta!r},"
        f"{s.params.alpha1!r},{s.params.beta1!r},{s.params.f!r},{s.params.z_l!r}\n"
        for s in schemes
    )
    (out / "TRUTH.csv").write_text(truth, encoding="utf-8", newline="")
    return folders


def with_layout(layout: Layout, **changes) -> Layout:
    """A copy of ``layout`` with some fields changed (None values are ignored)."""
    return replace(layout, **{k: v for k, v in changes.items() if v is not None})


def discharge_intervals_m2(test: SimulatedTest, layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """Each marker's discharge interval (lo, hi) [m**2] as ingest derives it from the files.

    Drawn in step k: cumulative mass after steps k-1 and k; undrawn: (total, NaN).
    """
    cum = np.concatenate([[0.0], np.cumsum(test.mass_kg)])
    k = test.step
    per_kg = 1.0 / (layout.bulk_density_kg_m3 * layout.model_thickness_mm * 1e-3)
    lo = np.where(k > 0, cum[np.maximum(k - 1, 0)], cum[-1]) * per_kg
    hi = np.where(k > 0, cum[k], np.nan) * per_kg
    return lo, hi


def simulated_observations(spec: SchemeSpec, layout: Layout, seeds, unit: str = "dm"):
    """Pooled MarkerObservations of one repetition per seed (for recovery tests and benchmarks)."""
    tests = [simulate_test(spec, i + 1, layout, np.random.default_rng(seed)) for i, seed in enumerate(seeds)]
    return pool_tests(tests, layout, spec.dip_deg, unit)


def pool_tests(tests, layout: Layout, dip_deg: float, unit: str = "dm"):
    """Simulated tests (one per repetition) as the fits take them: pooled MarkerObservations."""
    from pipeline.fits.observations import MarkerObservations

    parts, cum = [], []
    per_kg = 1.0 / (layout.bulk_density_kg_m3 * layout.model_thickness_mm * 1e-3)
    for i, test in enumerate(tests):
        lo, hi = discharge_intervals_m2(test, layout)
        parts.append((test.x0_mm * 1e-3, test.z0_mm * 1e-3, lo, hi, np.full(lo.size, i), test.step,
                      np.array(test.marker_id, object)))
        cum.append(np.cumsum(test.mass_kg) * per_kg)
    x, z, lo, hi, idx, step, ids = (np.concatenate(v) for v in zip(*parts))
    return MarkerObservations.from_si(x, z, lo, hi, idx, dip_deg, unit, step=step, cum_m2=cum, marker_id=ids)


def contaminate_observations(obs, misread: float, lost: float, seed: int):
    """A copy of ``obs`` with lab errors (pure, seeded): a share ``misread`` of the drawn
    markers get a step drawn uniformly from their test's steps, then a share ``lost`` of
    the drawn markers are recorded as never drawn. Intervals follow the recorded steps.
    """
    rng = np.random.default_rng(seed)
    step, lo, hi = obs.step.copy(), obs.ln_lo.copy(), obs.ln_hi.copy()
    drawn = np.flatnonzero(obs.drawn)
    n_steps = obs.n_steps().astype(int)
    wrong = rng.choice(drawn, size=int(round(misread * drawn.size)), replace=False)
    step[wrong] = rng.integers(1, n_steps[wrong] + 1)
    gone = rng.choice(drawn, size=int(round(lost * drawn.size)), replace=False)
    step[gone] = 0
    for i in np.flatnonzero(step != obs.step):
        cum = obs.ln_cum[obs.test_index[i]]
        k = step[i]
        lo[i] = cum[-1] if k == 0 else (cum[k - 2] if k > 1 else -np.inf)
        hi[i] = np.inf if k == 0 else cum[k - 1]
    return replace(obs, ln_lo=lo, ln_hi=hi, step=step)
