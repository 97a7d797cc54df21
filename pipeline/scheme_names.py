"""A scheme's short name, without importing the models (no SQLAlchemy).

``drawlab run --plan`` labels its steps with it at start-up; ``models.tables`` re-exports it
as the default of ``scheme.label``.
"""

from __future__ import annotations


def scheme_label(dip_deg: float, ore_width_m: float) -> str:
    """A scheme's short name, as in the test ids: 'D55-W40' (dip in degrees, width in cm)."""
    return f"D{dip_deg:g}-W{round(ore_width_m * 100, 6):g}"
