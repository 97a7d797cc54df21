"""Synthetic marker records from known parameters: the model's own virtual draw tests.

A simulated test stands in for the physical model: markers on a grid, each with the flow
law's discharged quantity times log-normal scatter, drawn in weighed steps of scattered
mass; markers beyond the final draw stay undrawn. Two-zone tests (``simulate_test``) put
each level's row on the inclined flow axis; any other law (``simulate_law_test``) on the
vertical axis. Pure and seeded: all randomness comes from the generator passed in.
``pipeline.labfiles.simulated`` writes such tests as lab folders. Lengths in mm unless a
parameter unit is named, masses in kg.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from datetime import date

import numpy as np

from pipeline.core.units import LENGTH_UNITS_M, discharge_m2
from pipeline.model.fits.observations import MarkerObservations
from pipeline.model.laws.base import FlowLaw
from pipeline.model.laws.two_zone import TwoZone
from pipeline.model.theory import TwoZoneParams, log_apex_discharge, log_discharge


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


def with_layout(layout: Layout, **changes) -> Layout:
    """A copy of ``layout`` with some fields changed (None values are ignored)."""
    return replace(layout, **{k: v for k, v in changes.items() if v is not None})


def discharge_intervals_m2(test: SimulatedTest, layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """Each marker's discharge interval (lo, hi) [m**2] as ingest derives it from the files.

    Drawn in step k: cumulative mass after steps k-1 and k; undrawn: (total, NaN).
    """
    cum = np.concatenate([[0.0], np.cumsum(test.mass_kg)])
    k = test.step
    constants = (layout.bulk_density_kg_m3, layout.model_thickness_mm * 1e-3)
    lo = discharge_m2(np.where(k > 0, cum[np.maximum(k - 1, 0)], cum[-1]), *constants)
    hi = discharge_m2(np.where(k > 0, cum[k], np.nan), *constants)
    return lo, hi


def simulated_observations(spec: SchemeSpec, layout: Layout, seeds, unit: str = "dm"):
    """Pooled MarkerObservations of one repetition per seed (for recovery tests and benchmarks)."""
    tests = [simulate_test(spec, i + 1, layout, np.random.default_rng(seed)) for i, seed in enumerate(seeds)]
    return pool_tests(tests, layout, spec.dip_deg, unit)


def pool_tests(tests, layout: Layout, dip_deg: float, unit: str = "dm"):
    """Simulated tests (one per repetition) as the fits take them: pooled MarkerObservations."""
    parts, cum = [], []
    constants = (layout.bulk_density_kg_m3, layout.model_thickness_mm * 1e-3)
    for i, test in enumerate(tests):
        lo, hi = discharge_intervals_m2(test, layout)
        parts.append((test.x0_mm * 1e-3, test.z0_mm * 1e-3, lo, hi, np.full(lo.size, i), test.step,
                      np.array(test.marker_id, object)))
        cum.append(discharge_m2(np.cumsum(test.mass_kg), *constants))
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


def simulate_law_test(law: FlowLaw, theta, layout: Layout, rng: np.random.Generator,
                      unit: str = "dm") -> SimulatedTest:
    """One test of a vertical-axis law (all randomness from ``rng``)."""
    unit_mm = LENGTH_UNITS_M[unit] / 1e-3
    levels = layout.level_spacing_mm * np.arange(1, layout.n_levels + 1)
    k = np.arange(-layout.markers_per_side, layout.markers_per_side + 1)
    x0 = np.tile(layout.row_spacing_mm * k, levels.size).astype(float)
    z0 = np.repeat(levels, k.size)
    ids = [f"L{i + 1:02d}-M{j + 1:02d}" for i in range(levels.size) for j in range(k.size)]
    ln_to_kg = ln_kg_per_area(layout, unit)
    true_ln_mass = law.log_discharge(x0 / unit_mm, z0 / unit_mm, theta) + ln_to_kg
    observed = true_ln_mass + layout.sigma * rng.standard_normal(x0.size)
    h = layout.final_height_mm / unit_mm
    final_mass = float(np.exp(law.log_discharge(*law.apex(h), theta) + ln_to_kg))
    masses, step = draw_steps(final_mass, observed, layout, rng)
    meta = {"law": law.name, "sigma": layout.sigma, "unit": unit}
    return SimulatedTest(meta, ids, x0, z0, step, masses, true_ln_mass, observed)


def simulate_law_observations(law: FlowLaw, theta, seeds, *, dip_deg: float, layout: Layout = Layout(),
                              unit: str = "dm") -> MarkerObservations:
    """Pooled observations of one test per seed, as the fits take them."""
    if isinstance(law, TwoZone):
        p = law.params(theta)
        return simulated_observations(SchemeSpec(dip_deg, 400.0, p, unit), layout, seeds, unit)
    tests = [simulate_law_test(law, np.asarray(theta, float), layout, np.random.default_rng(seed), unit)
             for seed in seeds]
    return pool_tests(tests, layout, dip_deg, unit)
