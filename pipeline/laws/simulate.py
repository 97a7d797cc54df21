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
from pipeline.simulate import (Layout, SchemeSpec, SimulatedTest, draw_steps, ln_kg_per_area, pool_tests,
                               simulated_observations)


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
