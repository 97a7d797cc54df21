"""Synthetic marker observations from any flow law, with the sample data's layout.

Like ``pipeline.simulate`` (which stays the simulator of the lab files, two-zone only):
markers on a grid centred on the vertical axis (two_zone: on its inclined axis, through
``pipeline.simulate`` itself), each with the law's ln Q0 plus normal scatter sigma, drawn
in weighed steps of scattered mass until the apex of the final height is drawn. Pure and
seeded: the same seeds give the same observations. Law parameters are in ``unit``.
"""

from __future__ import annotations

import numpy as np

from pipeline.fits.observations import LENGTH_UNITS_M, MarkerObservations
from pipeline.laws.base import FlowLaw
from pipeline.laws.two_zone import TwoZone
from pipeline.simulate import Layout, SchemeSpec, SimulatedTest, discharge_intervals_m2, simulated_observations


def _ln_to_kg(layout: Layout, unit: str) -> float:
    """ln of the mass [kg] of one unit**2 of area (per the model's thickness)."""
    return float(np.log(LENGTH_UNITS_M[unit] ** 2 * layout.bulk_density_kg_m3 * layout.model_thickness_mm * 1e-3))


def simulate_law_test(law: FlowLaw, theta, layout: Layout, rng: np.random.Generator,
                      unit: str = "dm") -> SimulatedTest:
    """One test of a vertical-axis law (all randomness from ``rng``)."""
    unit_mm = LENGTH_UNITS_M[unit] / 1e-3
    levels = layout.level_spacing_mm * np.arange(1, layout.n_levels + 1)
    k = np.arange(-layout.markers_per_side, layout.markers_per_side + 1)
    x0 = np.tile(layout.row_spacing_mm * k, levels.size).astype(float)
    z0 = np.repeat(levels, k.size)
    ids = [f"L{i + 1:02d}-M{j + 1:02d}" for i in range(levels.size) for j in range(k.size)]
    ln_to_kg = _ln_to_kg(layout, unit)
    true_ln_mass = law.log_discharge(x0 / unit_mm, z0 / unit_mm, theta) + ln_to_kg
    observed = true_ln_mass + layout.sigma * rng.standard_normal(x0.size)
    h = layout.final_height_mm / unit_mm
    final_mass = float(np.exp(law.log_discharge(*law.apex(h), theta) + ln_to_kg))
    n_steps = int(np.ceil(final_mass / layout.step_mass_kg * 1.2)) + 10
    masses = np.round(layout.step_mass_kg * np.exp(layout.step_mass_cv * rng.standard_normal(n_steps)), 3)
    cumulative = np.cumsum(masses)
    n_steps = int(np.searchsorted(cumulative, final_mass) + 1)
    masses, cumulative = masses[:n_steps], cumulative[:n_steps]
    step = np.searchsorted(cumulative, np.exp(observed)) + 1
    step[step > n_steps] = 0
    meta = {"law": law.name, "sigma": layout.sigma, "unit": unit}
    return SimulatedTest(meta, ids, x0, z0, step, masses, true_ln_mass, observed)


def simulate_law_observations(law: FlowLaw, theta, seeds, *, dip_deg: float, layout: Layout = Layout(),
                              unit: str = "dm") -> MarkerObservations:
    """Pooled observations of one test per seed, as the fits take them."""
    if isinstance(law, TwoZone):
        p = law.params(theta)
        return simulated_observations(SchemeSpec(dip_deg, 400.0, p, unit), layout, seeds, unit)
    parts = []
    for i, seed in enumerate(seeds):
        test = simulate_law_test(law, np.asarray(theta, float), layout, np.random.default_rng(seed), unit)
        lo, hi = discharge_intervals_m2(test, layout)
        parts.append((test.x0_mm * 1e-3, test.z0_mm * 1e-3, lo, hi, np.full(lo.size, i)))
    x, z, lo, hi, idx = (np.concatenate(v) for v in zip(*parts))
    return MarkerObservations.from_si(x, z, lo, hi, idx, dip_deg, unit)
