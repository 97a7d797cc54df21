"""Report figures (matplotlib, Agg canvas, no pyplot state): each function returns PNG bytes.

Lengths are drawn in the fit's length unit ``unit`` (dm by default), discharges as
ln(Q0) with Q0 in unit**2 (area per unit model thickness). One palette throughout:
draw heights from a sequential map, "ours" in blue, the paper in grey, z_L and the flow
axes in red.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence

import matplotlib
import matplotlib.lines
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

OURS = "#1f5fa8"
PAPER = "#6b6b6b"
AXIS = "#c0392b"
GRID = "#e6e6e6"
HEIGHT_CMAP = matplotlib.colormaps["viridis"]
PARAMETERS = ("alpha", "beta", "alpha1", "beta1", "f")
SYMBOLS = {"alpha": "α", "beta": "β", "alpha1": "α₁", "beta1": "β₁", "f": "f", "z_l": "z_L", "sigma": "σ"}
DPI = 110

STYLE = {
    "font.size": 9.5, "axes.titlesize": 10.5, "axes.titleweight": "bold", "axes.labelsize": 9.5,
    "axes.spines.top": False, "axes.spines.right": False, "axes.grid": True, "grid.color": GRID,
    "grid.linewidth": 0.8, "axes.axisbelow": True, "legend.frameon": False, "legend.fontsize": 8.5,
    "font.family": "DejaVu Sans",
    "axes.titley": 1.0,  # titles at the axes' top (no tick labels above them): not re-placed at each draw
}


def parameter_unit(name: str, unit: str) -> str:
    """The unit of a model parameter when lengths are in ``unit`` ('' for pure numbers)."""
    return {"z_l": unit, "beta": f"{unit}^(2−α)", "beta1": f"{unit}^(2−α₁)"}.get(name, "")


def new_figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def png_bytes(fig: Figure) -> bytes:
    """The figure as PNG (no time stamp in the metadata, so equal input gives equal bytes).

    The constrained layout is computed here, once, and then removed (``None``; ``"none"``
    leaves a placeholder engine, and with any engine ``savefig`` draws the whole figure
    twice: a silent draw for the layout, then the real one). Axis labels left empty get
    fixed coordinates, so that neither the layout nor the draw measures every tick label
    to place a label that shows nothing (the same pixels)."""
    for ax in fig.axes:
        if not ax.get_xlabel():
            ax.xaxis.set_label_coords(0.5, 0.0)
        if not ax.get_ylabel():
            ax.yaxis.set_label_coords(0.0, 0.5)
    if (engine := fig.get_layout_engine()) is not None:
        engine.execute(fig)
        fig.set_layout_engine(None)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI, metadata={"Software": None}, facecolor="white")
    return buffer.getvalue()


def height_colours(heights: Sequence[float]) -> dict[float, tuple]:
    """One colour per draw height, light to dark (the last one is never too pale)."""
    norm = Normalize(vmin=min(heights), vmax=max(heights) if len(heights) > 1 else max(heights) + 1)
    return {h: HEIGHT_CMAP(0.1 + 0.75 * norm(h)) for h in heights}


def pick_heights(heights: Sequence[float], count: int = 4) -> list[float]:
    """Up to ``count`` draw heights spread over the range, always with the highest."""
    heights = sorted(set(heights))
    if len(heights) <= count:
        return heights
    index = np.unique(np.round(np.linspace(len(heights) - 1, 0, count + 1)[:-1]).astype(int))
    return [heights[i] for i in sorted(index)]


def _outline(points: dict, apex: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """A closed IEZ outline: drawpoint, left boundary upwards, apex, right boundary down."""
    z, left, right = (np.asarray(points[k], float) for k in ("z", "x_left", "x_right"))
    order = np.argsort(z)
    z, left, right = z[order], left[order], right[order]
    xs = np.concatenate([[0.0], left, [apex[0]], right[::-1], [0.0]])
    zs = np.concatenate([[0.0], z, [apex[1]], z[::-1], [0.0]])
    return xs, zs


def ore_body_walls(z: np.ndarray, dip_deg: float, z_l: float, ore_width: float,
                   walls: tuple[float | None, float | None] | None = None) -> dict[str, np.ndarray]:
    """The ore body's walls in the IEZ figure's frame: x of the hanging wall and the footwall at heights z.

    Both walls dip at ``dip_deg``; the ore body between them is ``ore_width`` wide
    horizontally. ``walls`` = (footwall_x0, hanging_wall_x0): where the tests say the walls
    cross the drawpoint's level (either may be None: then it lies ``ore_width`` from the
    other). Without them the lab files do not say where the walls are, and they are drawn
    by a convention: parallel to and centred on the upper flow axis u(z) = (z − z_L) cot(dip),
    which the experiments found parallel to the upper (hanging) wall: hanging wall at
    u − W/2, footwall at u + W/2. Lengths in one unit [L]; z, the result, z_l and ore_width.
    """
    cot = 0.0 if dip_deg >= 90 else 1.0 / math.tan(math.radians(dip_deg))
    z = np.asarray(z, float)
    footwall_x0, hanging_x0 = walls if walls is not None else (None, None)
    if footwall_x0 is None and hanging_x0 is None:
        u = (z - z_l) * cot
        return {"hanging": u - 0.5 * ore_width, "footwall": u + 0.5 * ore_width}
    footwall_x0 = hanging_x0 + ore_width if footwall_x0 is None else footwall_x0
    hanging_x0 = footwall_x0 - ore_width if hanging_x0 is None else hanging_x0
    return {"hanging": hanging_x0 + z * cot, "footwall": footwall_x0 + z * cot}


def _iez_extent(z_l: float, cot: float, experimental: dict, theoretical: dict,
                ore_width: float | None, alternative=None, walls=None) -> tuple[float, float, float]:
    """Top and x range of the IEZ figure: every outline, point and wall fits in, the drawpoint centred
    as far as the content allows."""
    top = 1.1 * max([*experimental, *theoretical, z_l])
    more = list(alternative[1].values()) if alternative else []
    xs = [np.concatenate([d["x_left"], d["x_right"]]) for d in [*experimental.values(), *theoretical.values(), *more]]
    xs = np.concatenate([*xs, [-0.5 * z_l, 0.5 * z_l]])
    if ore_width and walls is not None and any(w is not None for w in walls):
        near = [w for w in walls if w is not None]  # the walls at the floor: shown with some room
        xs = np.concatenate([xs, [min(near) - 0.1 * ore_width, max(near) + 0.1 * ore_width]])
    elif ore_width:
        xs = np.concatenate([xs, [-0.5 * ore_width, (top - z_l) * cot + 0.5 * ore_width]])
    lo, hi = float(np.nanmin(xs)), float(np.nanmax(xs))
    margin = 0.06 * (hi - lo)
    return top, lo - margin, hi + margin


WALL = "#7a7a7a"


def draw_iez(ax, title: str, dip_deg: float, z_l: float, unit: str, experimental: dict[float, dict],
             theoretical: dict[float, dict], ore_width: float | None = None,
             alternative: tuple[str, dict[float, dict]] | None = None,
             walls: tuple[float | None, float | None] | None = None) -> None:
    """Fig. 4 of the paper, our way, on ``ax``: experimental IEZ points, theoretical outlines, axes, walls.

    ``experimental``/``theoretical``: {draw height: {"z", "x_left", "x_right": arrays}}, all
    lengths in ``unit`` (theoretical ones dense enough to draw as a line). z_L is a
    horizontal line; the lower flow axis is x = 0 below it and the upper flow axis
    u(z) = (z − z_L) cot(dip) above it. ``ore_width`` [unit]: when given, the hanging wall
    and the footwall of the ore body are drawn (``ore_body_walls``): from the floor where
    ``walls`` = (footwall_x0, hanging_wall_x0) says they are, else above z_L by the
    convention of ``ore_body_walls``. ``alternative``
    = (law name, outlines like ``theoretical``): the preferred flow law's IEZ when it is not
    two_zone, dashed in the same colours (vertical axis: apex at x = 0). Equal aspect.
    """
    heights = sorted(set(experimental) | set(theoretical))
    colours = height_colours(heights) if heights else {}
    cot = 0.0 if dip_deg >= 90 else 1.0 / math.tan(math.radians(dip_deg))
    top, x_lo, x_hi = _iez_extent(z_l, cot, experimental, theoretical, ore_width, alternative, walls)
    for h in heights:
        colour = colours[h]
        apex_x = (h - z_l) * cot if h > z_l else 0.0
        if h in theoretical and len(theoretical[h]["z"]):
            xs, zs = _outline(theoretical[h], (apex_x, h))
            ax.plot(xs, zs, color=colour, lw=2.0, label=f"H = {h:g} {unit}", zorder=2)
        if alternative and h in alternative[1] and len(alternative[1][h]["z"]):
            xs, zs = _outline(alternative[1][h], (0.0, h))
            ax.plot(xs, zs, color=colour, lw=1.4, ls=(0, (4, 2)), zorder=2)
        if h in experimental and len(experimental[h]["z"]):
            pts = experimental[h]
            ax.scatter(np.concatenate([pts["x_left"], pts["x_right"]]), np.concatenate([pts["z"], pts["z"]]),
                       s=26, color=colour, edgecolor="white", linewidth=0.7, zorder=3)
    zl_line = ax.axhline(z_l, color=AXIS, lw=1.1, ls="--", zorder=1)
    low_axis, = ax.plot([0, 0], [0, z_l], color=AXIS, lw=1.0, ls=":", zorder=1)
    z_axis = np.array([z_l, top])
    up_axis, = ax.plot((z_axis - z_l) * cot, z_axis, color=AXIS, lw=1.5, ls="-.", zorder=1)
    extra = []
    if ore_width:
        known = walls is not None and any(w is not None for w in walls)
        z_walls = np.array([0.0, top]) if known else z_axis
        lines = ore_body_walls(z_walls, dip_deg, z_l, ore_width, walls)
        hanging, = ax.plot(lines["hanging"], z_walls, color=WALL, lw=3.0, solid_capstyle="butt", zorder=1,
                           label="_hanging wall")
        footwall, = ax.plot(lines["footwall"], z_walls, color=WALL, lw=3.0, ls=(0, (6, 2)), zorder=1,
                            label="_footwall")
        ax.fill_betweenx(z_walls, lines["hanging"], lines["footwall"], color=WALL, alpha=0.07, lw=0, zorder=0)
        where = "where the tests record them" if known else "by convention: centred on the upper flow axis"
        extra = [(hanging, "hanging wall (upper inclined wall)"),
                 (footwall, f"footwall; ore body {ore_width:g} {unit} wide horizontally; {where}")]
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(0, top)
    ax.set_aspect("equal", adjustable="box")
    ax.annotate("z_L", xy=(1.0, z_l), xycoords=("axes fraction", "data"), xytext=(4, 0),
                textcoords="offset points", color=AXIS, ha="left", va="center", fontsize=9, fontweight="bold")
    ax.annotate("upper flow axis", xy=((top - z_l) * cot, top), xytext=(-6, -4), textcoords="offset points",
                rotation=dip_deg if cot else 90.0, rotation_mode="anchor", color=AXIS, fontsize=8,
                ha="right", va="bottom", zorder=4)
    ax.scatter([0], [0], marker="v", s=70, color="black", zorder=4, clip_on=False)
    ax.set_xlabel(f"x, horizontal distance from the drawpoint axis [{unit}]")
    ax.set_ylabel(f"z, height above the drawpoint [{unit}]")
    ax.set_title(f"{title}: isolated extraction zone (dip {dip_deg:g}°)")
    handles, labels = ax.get_legend_handles_labels()
    dot = matplotlib.lines.Line2D([], [], ls="", marker="o", color="0.35", markeredgecolor="white")
    line = matplotlib.lines.Line2D([], [], color="0.35", lw=2.0)
    if alternative:
        dashed = matplotlib.lines.Line2D([], [], color="0.35", lw=1.4, ls=(0, (4, 2)))
        extra.insert(0, (dashed, f"preferred law: {alternative[0]} (fit, same heights)"))
    extra = [(dot, "experimental (pooled)"), (line, "theoretical (two-zone fit)"),
             (zl_line, f"demarcation level z_L = {z_l:.3g} {unit}"), (low_axis, "lower flow axis x = 0"),
             (up_axis, f"upper flow axis u(z) = (z − z_L)·cot {dip_deg:g}°"), *extra]
    ax.legend([*handles, *(h for h, _ in extra)], [*labels, *(t for _, t in extra)],
              loc="upper center", bbox_to_anchor=(0.5, -0.09), ncols=2, fontsize=7.5)  # below: hides no wall


def iez_figure(title: str, dip_deg: float, z_l: float, unit: str, experimental: dict[float, dict],
               theoretical: dict[float, dict], ore_width: float | None = None,
               alternative: tuple[str, dict[float, dict]] | None = None,
               walls: tuple[float | None, float | None] | None = None) -> bytes:
    """``draw_iez`` on a new figure, as PNG bytes."""
    cot = 0.0 if dip_deg >= 90 else 1.0 / math.tan(math.radians(dip_deg))
    top, x_lo, x_hi = _iez_extent(z_l, cot, experimental, theoretical, ore_width, alternative, walls)
    with matplotlib.rc_context(STYLE):
        fig = new_figure(float(np.clip(5.6 * (x_hi - x_lo) / top + 1.0, 5.6, 9.5)), 7.6)
        draw_iez(fig.add_subplot(), title, dip_deg, z_l, unit, experimental, theoretical, ore_width, alternative,
                 walls)
        return png_bytes(fig)


def residual_figure(title: str, unit: str, level: np.ndarray, residual: np.ndarray, drawn: np.ndarray,
                    heldout: np.ndarray | None = None) -> bytes:
    """Randomized quantile residuals of the pooled fit (view marker_residual), every marker.

    Left: residual Φ⁻¹(PIT) per marker level z [unit], drawn and undrawn markers alike,
    with the mean per level and the band ±2 of N(0, 1), the residuals' distribution when
    the model is right. Right: their normal quantile plot against N(0, 1) (and the
    held-out residuals' when given).
    """
    from scipy.special import ndtri

    ok = np.isfinite(residual)
    level, residual, drawn = level[ok], residual[ok], drawn[ok]
    levels = np.unique(np.round(level, 9))
    with matplotlib.rc_context(STYLE):
        fig = new_figure(9.6, 4.0)
        left, right = fig.subplots(1, 2, width_ratios=[1.25, 1])
        left.axhspan(-2, 2, color=OURS, alpha=0.08, label="±2 (N(0, 1))")
        left.axhline(0, color="black", lw=1)
        rng = np.random.default_rng(0)
        width = 0.18 * (np.min(np.diff(levels)) if levels.size > 1 else 1.0)
        jitter = level + rng.uniform(-width, width, level.size)
        left.scatter(jitter[drawn], residual[drawn], color=OURS, s=6, alpha=0.45, linewidths=0, label="drawn")
        left.scatter(jitter[~drawn], residual[~drawn], color=PAPER, s=6, alpha=0.45, linewidths=0, label="undrawn")
        means = [np.mean(residual[np.isclose(level, z)]) for z in levels]
        left.plot(levels, means, color=AXIS, marker="o", ms=4, lw=1.4, label="mean per level")
        left.set_xlabel(f"marker level z [{unit}]")
        left.set_ylabel("randomized quantile residual Φ⁻¹(PIT)")
        left.set_title("residuals by level")
        left.legend(loc="upper right", ncols=2)
        for values, colour, label in ((residual, OURS, "pooled fit"), (heldout, AXIS, "held out")):
            if values is None:
                continue
            v = np.sort(values[np.isfinite(values)])
            if v.size:
                q = ndtri((np.arange(1, v.size + 1) - 0.5) / v.size)
                right.plot(q, v, color=colour, lw=1.6, label=label)
        right.plot([-4, 4], [-4, 4], color="black", lw=1, ls="--", label="N(0, 1)")
        right.set_xlim(-4, 4)
        right.set_xlabel("N(0, 1) quantile")
        right.set_ylabel("residual quantile")
        right.set_title("normal quantile plot")
        right.legend(loc="upper left")
        fig.suptitle(f"{title}: randomized quantile residuals ({residual.size} markers)", fontweight="bold")
        return png_bytes(fig)


def robust_limits(points: Sequence[float | None], intervals: Sequence[tuple[float | None, float | None]] = (),
                  reach: float = 10.0) -> tuple[float, float]:
    """Axis limits that one absurd value cannot stretch.

    The window is the median of ``points`` (estimates) ± ``reach`` robust spreads (1.4826 ×
    their median absolute deviation, at least a tenth of the median's size); the limits
    span the points and the ``intervals``' ends inside it, with a margin. Values outside
    are for the caller to mark at the edge (``outside``).
    """
    pts = np.array([p for p in points if p is not None and np.isfinite(p)], float)
    ends = np.array([e for pair in intervals for e in pair if e is not None and np.isfinite(e)], float)
    if pts.size == 0:
        pts = ends
    if pts.size == 0:
        return 0.0, 1.0
    centre = float(np.median(pts))
    spread = max(1.4826 * float(np.median(np.abs(pts - centre))), 0.1 * abs(centre))
    if spread == 0.0:  # every estimate at zero: the intervals' own size, else unit size
        widths = [abs(e) for e in ends if e != 0.0]
        spread = float(np.median(widths)) if widths else 1.0
    values = np.concatenate([pts, ends])
    shown = values[np.abs(values - centre) <= reach * spread]
    low, high = float(shown.min()), float(shown.max())
    pad = 0.15 * (high - low) if high > low else spread
    return low - pad, high + pad


def repeatability_plot(title: str, unit: str, repetitions: list[dict], pooled: dict | None,
                       paper: dict | None, names: Sequence[str] = PARAMETERS) -> Figure:
    """The figure of ``repeatability_figure`` (a ``Figure``, to inspect its axes).

    Each axis has ``robust_limits``: an estimate beyond them is a triangle at the edge with
    its value as text, an interval beyond them runs to the edge.
    """
    with matplotlib.rc_context(STYLE):
        fig = new_figure(2.0 * len(names) + 0.6, 3.1)
        axes = fig.subplots(1, len(names))
        for ax, name in zip(np.atleast_1d(axes), names):
            labels = [f"R{r['repetition']}" for r in repetitions] + ["pooled"]
            rows = [*repetitions, pooled]
            reference = paper.get(name) if paper else None
            points = [row.get(name) for row in rows if row is not None] + [reference]
            intervals = [(row.get(f"{name}_ci_low"), row.get(f"{name}_ci_high")) for row in rows if row is not None]
            bottom, top = robust_limits(points, intervals)
            shown = {False: [], True: []}  # pooled? -> (x, value, low, high)
            for i, row in enumerate(rows):
                if row is None or row.get(name) is None or np.isnan(row[name]):
                    continue
                value = row[name]
                is_pooled = i == len(repetitions)
                if not bottom <= value <= top:
                    _mark_outside(ax, i, value, bottom, top, OURS if is_pooled else "0.25")
                    continue
                lo, hi = row.get(f"{name}_ci_low"), row.get(f"{name}_ci_high")
                lo, hi = (None, None) if lo is None or hi is None else \
                    (max(min(lo, value), bottom), min(max(hi, value), top))
                shown[is_pooled].append((i, value, lo, hi))
                if is_pooled and lo is not None and hi > lo:
                    ax.axhspan(lo, hi, color=OURS, alpha=0.10, zorder=0)
            for is_pooled, points in shown.items():
                _errorbars(ax, points, "y", fmt="D" if is_pooled else "o", ms=6 if is_pooled else 5,
                           color=OURS if is_pooled else "0.25", capsize=3, lw=1.3)
            if reference is not None and bottom <= reference <= top:
                ax.axhline(reference, color=PAPER, ls="--", lw=1.1, label="paper")
            ax.set_xticks(range(len(labels)), labels)
            ax.set_xlim(-0.6, len(labels) - 0.4)
            ax.set_ylim(bottom, top)
            symbol, p_unit = SYMBOLS.get(name, name), parameter_unit(name, unit)
            ax.set_title(symbol + (f" [{p_unit}]" if p_unit else ""))
        first = np.atleast_1d(axes)[0]
        if paper and first.get_legend_handles_labels()[0]:
            first.legend(loc="best")
        fig.suptitle(f"{title}: repeatability, per-repetition fits (95 % intervals) and the pooled fit",
                     fontweight="bold")
        return fig


def _errorbars(ax, points: list[tuple], axis: str, **style) -> None:
    """Points (position, value, low, high) with their intervals (low or high None: no bar) in one
    ``errorbar`` call (each call costs milliseconds); the values run along ``axis`` ("x" or "y")."""
    if not points:
        return
    at, values, low, high = (np.array([math.nan if v is None else v for v in column], float)
                             for column in zip(*points))
    spread = [values - low, high - values]  # NaN: no bar
    if axis == "y":
        ax.errorbar(at, values, yerr=spread, **style)
    else:
        ax.errorbar(values, at, xerr=spread, **style)


def _mark_outside(ax, x: float, value: float, bottom: float, top: float, colour) -> None:
    """An estimate beyond the axis: a triangle at the edge it lies past, its value beside it."""
    above = value > top
    edge = 0.96 if above else 0.04  # in axes fractions: just inside the edge
    at_edge = ax.get_xaxis_transform()  # x in data, y in axes fractions
    ax.plot([x], [edge], marker="^" if above else "v", ms=8, color=colour, transform=at_edge, zorder=4,
            linestyle="none", gid="outside")
    ax.annotate(f"{value:.3g}", (x, edge), xycoords=at_edge, xytext=(0, -8 if above else 8),
                textcoords="offset points", ha="center", va="top" if above else "bottom", fontsize=7.5,
                color=colour)


def repeatability_figure(title: str, unit: str, repetitions: list[dict], pooled: dict | None,
                         paper: dict | None, names: Sequence[str] = PARAMETERS) -> bytes:
    """Per-repetition estimates with 95 % intervals beside the pooled fit (and the paper's value).

    ``repetitions``: dicts with "repetition" and, per parameter, the value and its
    "<name>_ci_low"/"<name>_ci_high"; ``pooled`` the same for the pooled fit. One absurd
    estimate or interval does not stretch an axis (``robust_limits``).
    """
    with matplotlib.rc_context(STYLE):
        return png_bytes(repeatability_plot(title, unit, repetitions, pooled, paper, names))


def overview_figure(schemes: list[str], ours: list[dict], paper: list[dict | None], unit: str,
                    names: Sequence[str] = PARAMETERS) -> bytes:
    """Every scheme's pooled estimates with 95 % intervals beside the paper's Table 1 values."""
    with matplotlib.rc_context(STYLE):
        fig = new_figure(2.3 * len(names), 3.3)
        axes = np.atleast_1d(fig.subplots(1, len(names), sharey=True))
        positions = np.arange(len(schemes))
        for ax, name in zip(axes, names):
            _errorbars(ax, [(y, row[name], row.get(f"{name}_ci_low"), row.get(f"{name}_ci_high"))
                            for y, row in zip(positions, ours) if row.get(name) is not None], "x",
                       fmt="o", color=OURS, ms=5, capsize=3, lw=1.3)
            refs = [(ref[name], y) for y, ref in zip(positions, paper) if ref and ref.get(name) is not None]
            if refs:
                ax.scatter(*zip(*refs), marker="*", s=70, color=PAPER, zorder=3)
            p_unit = parameter_unit(name, unit)
            ax.set_title(SYMBOLS.get(name, name) + (f" [{p_unit}]" if p_unit else ""))
            ax.margins(x=0.15)
        axes[0].set_yticks(positions, schemes)
        axes[0].invert_yaxis()
        axes[0].scatter([], [], marker="o", color=OURS, label="drawlab, pooled (95 % CI)")
        axes[0].scatter([], [], marker="*", s=70, color=PAPER, label="paper, Table 1")
        fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncols=2)
        fig.suptitle("Fitted parameters of every scheme beside the paper's Table 1", fontweight="bold")
        return png_bytes(fig)


def forecast_figure(title: str, series: list[tuple[str, dict, float | None]]) -> bytes:
    """Recovery and dilution forecasts of several schemes on one geometry.

    ``series``: (scheme label, curve arrays as in ``report.data.FORECAST_CURVE_COLUMNS``,
    drawn mass at the dilution entry [kg] or None). Panels: recovery and dilution against
    the drawn mass with their 5-95 % bands, the recovery-dilution curve, and the model's
    mass balance area(IEZ)/Q.
    """
    colours = matplotlib.colormaps["tab10"]
    with matplotlib.rc_context(STYLE):
        fig = new_figure(10.0, 6.4)
        (ax_r, ax_d), (ax_rd, ax_mb) = fig.subplots(2, 2)
        for i, (label, c, entry_kg) in enumerate(series):
            colour = colours(i % 10)
            m = c["drawn_mass_kg"]
            for ax, name in ((ax_r, "recovery"), (ax_d, "dilution")):
                ax.plot(m, c[name], color=colour, lw=1.5, label=label)
                lo, hi = c[f"{name}_p05"], c[f"{name}_p95"]
                if np.isfinite(lo).any():
                    ax.fill_between(m, lo, hi, color=colour, alpha=0.18, lw=0)
            if entry_kg is not None and entry_kg > 0:
                ax_r.axvline(entry_kg, color=colour, lw=0.8, ls=":")
            ax_rd.plot(c["dilution"], c["recovery"], color=colour, lw=1.5, label=label)
            ax_mb.plot(m, c["iez_area"] / c["drawn"], color=colour, lw=1.5, label=label)
        ax_r.set(title="Recovery R (band: 5–95 % of parameter samples)", xlabel="drawn mass [kg]", ylabel="R")
        ax_d.set(title="Dilution D", xlabel="drawn mass [kg]", ylabel="D")
        ax_rd.set(title="Recovery against dilution", xlabel="dilution D", ylabel="recovery R")
        ax_mb.set(title="Mass balance: area(IEZ) / drawn Q (1 in zone A)", xlabel="drawn mass [kg]",
                  ylabel="area / Q")
        for ax in (ax_r, ax_d, ax_rd):
            ax.set_ylim(bottom=0)
        ax_r.legend(loc="lower right")
        fig.suptitle(title, fontweight="bold")
        return png_bytes(fig)
