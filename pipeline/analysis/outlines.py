"""Fitted outlines drawn densely for figures: the model between the stored marker levels.

Pure: ``dense_outline`` evaluates a stored two-zone fit's IEZ at many more levels than the
markers', so a figure's line is smooth and passes through every stored point;
``preferred_outlines`` does the same for another flow law's estimates. Lengths in the
fit's unit.
"""

from __future__ import annotations

import numpy as np

from pipeline.model.laws import make_law
from pipeline.model.theory import TwoZoneParams, iez_outline


def dense_outline(stored: dict, height: float, fit: dict, dip_deg: float, n: int = 160) -> dict:
    """A stored theoretical IEZ outline (at the marker levels) with the same model between them.

    The fit's IEZ is evaluated at ``n`` more levels up to ``height`` [fit unit], so the line
    is smooth and passes through every stored point.
    """
    params = TwoZoneParams(fit["alpha"], fit["beta"], fit["alpha1"], fit["beta1"], fit["f"], fit["z_l"], dip_deg)
    z = np.union1d(np.linspace(0.0, height, n + 1)[1:], height * np.geomspace(1e-6, 0.05, 30))  # closes at 0
    left, right = iez_outline(height, z, params)
    keep = np.isfinite(left) & np.isfinite(right)
    z_all = np.concatenate([stored["z"], z[keep]])
    order = np.argsort(z_all, kind="stable")
    return {"z": z_all[order], "x_left": np.concatenate([stored["x_left"], left[keep]])[order],
            "x_right": np.concatenate([stored["x_right"], right[keep]])[order]}


def preferred_outlines(law: dict, heights, unit: str, n: int = 160) -> dict[float, dict] | None:
    """The preferred law's IEZ outline [unit] for each draw height (None when its estimates are missing)."""
    flow = make_law(law["model"])
    if law.get("unit") != unit or any(law["estimate"].get(k) is None for k in flow.names):
        return None
    theta = np.array([law["estimate"][k] for k in flow.names], float)
    out = {}
    for h in heights:
        z = np.union1d(np.linspace(0.0, h, n + 1)[1:], h * np.geomspace(1e-6, 0.05, 30))
        left, right = flow.outline(h, z, theta)
        keep = np.isfinite(left) & np.isfinite(right)
        out[h] = {"z": z[keep], "x_left": left[keep], "x_right": right[keep]}
    return out
