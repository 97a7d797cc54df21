"""Units drawlab reads and states, and the one rule that turns drawn mass into discharge.

Lengths in the lab files are in ``length_unit``, masses in ``mass_unit``; the database
holds metres and kilograms. A marker's discharged quantity is an area per unit model
thickness: the mass drawn before it came out divided by the bulk density and the model's
thickness (the paper's Q, §3). The SQL view ``marker_discharge`` applies the same rule in
SQL (``models.views``); a test holds the two equal.
"""

from __future__ import annotations

#: How many of each length unit make a metre (exact, so that x / n is what the lab wrote).
LENGTH_UNITS = {"mm": 1000.0, "cm": 100.0, "dm": 10.0, "m": 1.0}
#: Metres in one of each length unit (1 / LENGTH_UNITS, the same doubles as 1e-3 ... 1).
LENGTH_UNITS_M = {unit: 1.0 / per_m for unit, per_m in LENGTH_UNITS.items()}
#: How many of each mass unit make a kilogram.
MASS_UNITS = {"g": 1000.0, "kg": 1.0}


def area_density_kg_m2(bulk_density_kg_m3, model_thickness_m):
    """Mass of one square metre of the model's plane [kg/m^2]: bulk density times thickness."""
    return bulk_density_kg_m3 * model_thickness_m


def discharge_m2(mass_kg, bulk_density_kg_m3, model_thickness_m):
    """The discharged quantity [m^2] of a drawn mass [kg] (numbers or numpy arrays)."""
    return mass_kg / area_density_kg_m2(bulk_density_kg_m3, model_thickness_m)
