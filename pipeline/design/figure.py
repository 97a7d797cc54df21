"""The design figure: each layout's markers over the fitted IEZ (matplotlib, PNG bytes).

One panel per layout (as tested, each layout file, the greedy design): the fitted model's
IEZ outlines for four draw heights up to the highest marker level, z_L, the flow axes,
and one test's markers. Lengths in the parameters' unit.
"""

from __future__ import annotations

import matplotlib
import numpy as np

from pipeline.figures import AXIS, OURS, STYLE, _new_figure, height_colours, ore_body_walls, png_bytes
from pipeline.theory import iez_outline


def _draw_panel(ax, proposal, heights, ore_width: float | None) -> None:
    pt = proposal.point
    p, unit = pt.params, pt.unit
    colours = height_colours(heights)
    for h in heights:
        z = np.linspace(1e-3 * h, h, 120)[:-1]
        left, right = iez_outline(h, z, p)
        ok = np.isfinite(left) & np.isfinite(right)
        apex_x = (h - p.z_l) * p.cot_dip if h > p.z_l else 0.0
        xs = np.concatenate([[0.0], left[ok], [apex_x], right[ok][::-1], [0.0]])
        zs = np.concatenate([[0.0], z[ok], [h], z[ok][::-1], [0.0]])
        ax.plot(xs, zs, color=colours[h], lw=1.6, label=f"IEZ, H = {h:.3g} {unit}", zorder=2)
    top = 1.05 * max(max(heights), float(np.max(proposal.positions[1])))
    ax.axhline(p.z_l, color=AXIS, lw=1.0, ls="--", zorder=1, label=f"z_L = {p.z_l:.3g} {unit}")
    ax.plot([0, 0], [0, p.z_l], color=AXIS, lw=1.0, ls=":", zorder=1)
    ax.plot([0, (top - p.z_l) * p.cot_dip], [p.z_l, top], color=AXIS, lw=1.3, ls="-.", zorder=1,
            label="flow axes")
    if ore_width:
        zz = np.array([p.z_l, top])
        walls = ore_body_walls(zz, p.dip_deg, p.z_l, ore_width)
        ax.fill_betweenx(zz, walls["hanging"], walls["footwall"], color="0.5", alpha=0.08, lw=0, zorder=0)
    x, z = proposal.positions
    ax.scatter(x, z, s=7, color=OURS, linewidths=0, zorder=3, label=f"markers ({len(x)} a test)")
    ax.set_ylim(0, top)
    ax.set_aspect("equal", adjustable="box")
    ax.set_title(f"{proposal.name}: {proposal.repetitions} × {len(x)} markers, steps {proposal.step_mass_kg:.3g} kg")
    ax.set_xlabel(f"x [{unit}]")
    ax.set_ylabel(f"z [{unit}]")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.17), ncols=2, fontsize=7)  # below: hides no marker


def design_figure(proposals, label: str, ore_width: float | None = None) -> bytes:
    """PNG bytes: one panel per proposal (``command.Proposal``: name, point, positions, ...)."""
    shown = [p for p in proposals if p.positions is not None and len(p.positions[0])]
    z_top = max(float(np.max(p.positions[1])) for p in shown)
    heights = list(np.linspace(z_top / 4, z_top, 4))
    with matplotlib.rc_context(STYLE):
        fig = _new_figure(4.6 * len(shown), 5.6)
        axes = fig.subplots(1, len(shown), squeeze=False)[0]
        for ax, proposal in zip(axes, shown):
            _draw_panel(ax, proposal, heights, ore_width)
        fig.suptitle(f"{label}: planned marker positions over the fitted IEZ")
        return png_bytes(fig)
