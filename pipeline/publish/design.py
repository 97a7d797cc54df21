"""``drawlab design``: predicted precision of the layout as tested and of proposed layouts,
advice (greedy positions, repetitions, step mass), the rows of ``design_prediction`` and a
figure. The maths is in ``pipeline.model.design``.

The figure: one panel per layout (as tested, each layout file, the greedy design) with the
fitted model's IEZ outlines for four draw heights up to the highest marker level, z_L, the
flow axes, and one test's markers. Lengths in the parameters' unit.
"""

from __future__ import annotations

import io
import math
import shutil
import sys
from pathlib import Path

import matplotlib
import numpy as np

from pipeline.core.errors import UserError
from pipeline.core.units import LENGTH_UNITS_M
from pipeline.model.design.information import Precision
from pipeline.model.design.layout import Layout, LayoutError, parse_layout
from pipeline.model.design.proposals import AsTested, DesignInputError, Proposal, design, parse_targets
from pipeline.model.theory import iez_outline
from pipeline.publish.figures import AXIS, OURS, STYLE, height_colours, new_figure, ore_body_walls, png_bytes


def read_layout(path: Path) -> Layout:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise UserError(f"{path}: cannot read the layout file: {getattr(err, 'strerror', None) or err}") from None
    try:
        return parse_layout(text, path.stem)
    except LayoutError as err:
        raise UserError(f"{path}: {err}") from None


def _pct(v) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{100 * v:.1f} %"


def design_table(proposals: list[Proposal], stored_se: dict | None, targets: dict) -> str:
    """Side by side: each parameter's predicted relative SE per layout (and the stored fit's)."""
    from rich import box
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    first = proposals[0]
    unit = first.point.unit
    table = Table(box=box.SIMPLE, title=Text(f"predicted relative standard errors of the default fit (value: "
                                             f"{first.name}, lengths in {unit})"), title_justify="left", pad_edge=False)
    table.add_column("parameter", no_wrap=True)
    table.add_column("value", justify="right")
    if stored_se is not None:
        table.add_column("stored fit", justify="right")
    for p in proposals:
        table.add_column(Text(p.name), justify="right", no_wrap=True)
    if targets:
        table.add_column("target", justify="right")
    names = list(dict.fromkeys(n for p in proposals for n in p.prediction.names))  # a layout may free p
    for name in names:
        v = first.point.value(name)
        cells = [name, f"{v:.4g}"]
        if stored_se is not None:
            stored = stored_se.get(name)
            held = name not in first.prediction.names  # a p on its constraint: no relative SE
            cells.append(_pct(stored / v if stored is not None and v and not held else math.nan))
        cells += [_pct(p.prediction.rel_se.get(name)) for p in proposals]
        if targets:
            cells.append(_pct(targets.get(name)))
        table.add_row(*(Text(c) for c in cells))
    extra = [("markers per test", lambda p: str(p.n_markers)), ("repetitions", lambda p: str(p.repetitions)),
             ("step mass [kg]", lambda p: f"{p.step_mass_kg:.3g}")]
    if targets:
        extra += [("repetitions for target", lambda p: "-" if p.repetitions_needed is None else str(p.repetitions_needed)),
                  ("largest step for target [kg]", lambda p: "none" if p.largest_step_kg is None
                   else f"{p.largest_step_kg:.3g}")]
    for label, cell in extra:
        cells = [label, "", *([""] if stored_se is not None else []), *[cell(p) for p in proposals],
                 *([""] if targets else [])]
        table.add_row(*(Text(c) for c in cells))
    width = shutil.get_terminal_size((200, 24)).columns if sys.stdout.isatty() else 200
    buffer = io.StringIO()
    Console(file=buffer, width=width, color_system=None, force_terminal=False, highlight=False).print(table)
    return "\n".join(line.rstrip() for line in buffer.getvalue().rstrip().splitlines())


def strongest_correlation(pred: Precision) -> str:
    """The predicted correlation of largest magnitude, e.g. 'alpha1 and beta1 correlated -0.99'."""
    corr = np.triu(np.nan_to_num(pred.correlation), 1)
    i, j = np.unravel_index(int(np.argmax(np.abs(corr))), corr.shape)
    if not pred.identified:
        return "the information is singular: some parameter is not identified on this layout"
    return f"strongest predicted correlation {pred.names[i]} and {pred.names[j]}: {corr[i, j]:+.2f}"


def design_command(label: str, layout_paths: list[Path], raw_targets: list[str], budget: int | None,
                   db: str | None, out: Path, echo=print) -> int:
    """The body of ``drawlab design`` (exit status)."""
    from sqlalchemy.orm import Session

    from pipeline.store import db as dbmod
    from pipeline.store.design import find_scheme, load_as_tested, store_prediction, stored_fit

    targets = parse_targets(raw_targets)
    if budget is not None and budget < 1:
        raise UserError(f"--budget-markers: must be at least 1, got {budget}")
    layouts = [(path, read_layout(path)) for path in layout_paths]
    names = [layout.name for _, layout in layouts]
    if len(set(names)) != len(names):
        raise UserError(f"--layout: two layouts are named {sorted(n for n in names if names.count(n) > 1)[0]!r}")
    engine = dbmod.make_engine(dbmod.resolve_url(db))
    try:
        dbmod.upgrade_to_head(engine)
        with Session(engine) as session:
            try:
                scheme = find_scheme(session, label)
                fit = stored_fit(session, scheme)
                if fit is None and not any(layout.parameters for _, layout in layouts):
                    raise DesignInputError(f"--scheme: scheme {label} has no usable default fit (run drawlab run "
                                           "first) and no layout gives [parameters]")
                tested = load_as_tested(session, scheme, fit.point.unit if fit else "dm")
            except DesignInputError as err:
                raise UserError(str(err)) from None
            proposals = design(tested, fit.point if fit else None, layouts, targets, budget)
            for p in proposals:
                store_prediction(session, scheme.id, p.name, p.prediction, n_markers=p.n_markers,
                                 repetitions=p.repetitions, step_mass_kg=p.step_mass_kg, unit=p.point.unit)
            session.commit()
    finally:
        dbmod.checkpoint(engine)
        engine.dispose()
    echo(design_table(proposals, fit.se if fit else None, targets))
    for p in proposals:
        echo(f"{p.name}: {strongest_correlation(p.prediction)}")
    figure = write_figure(proposals, tested, out)
    echo(f"rows in view design_prediction (scheme {label}); figure: {figure}")
    return 0


def write_figure(proposals: list[Proposal], tested: AsTested, out: Path) -> Path:
    """out/design/design_SCHEME.png: each layout's markers over the fitted IEZ."""
    from pipeline.core.tempfiles import write_atomic
    from pipeline.store.design import design_figure_path

    path = design_figure_path(out, tested.label)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = design_figure(proposals, tested.label, tested.ore_width_m / LENGTH_UNITS_M[proposals[0].point.unit])
    return write_atomic(path, data)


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
    ax.scatter(x, z, s=7, color=OURS, linewidths=0, zorder=3, label="markers")
    ax.set_ylim(0, top)
    ax.set_aspect("equal", adjustable="box")
    ax.set_title(f"{proposal.name}: {proposal.repetitions} × {len(x)} markers, steps {proposal.step_mass_kg:.3g} kg")
    ax.set_xlabel(f"x [{unit}]")
    ax.set_ylabel(f"z [{unit}]")


def design_plot(proposals, label: str, ore_width: float | None = None):
    """The ``Figure`` of ``design_figure``: one panel per proposal, one legend below them all
    (the panels share heights and lines; the constrained layout keeps it inside the figure)."""
    shown = [p for p in proposals if p.positions is not None and len(p.positions[0])]
    z_top = max(float(np.max(p.positions[1])) for p in shown)
    heights = list(np.linspace(z_top / 4, z_top, 4))
    with matplotlib.rc_context(STYLE):
        fig = new_figure(4.6 * len(shown), 5.6)
        axes = fig.subplots(1, len(shown), squeeze=False)[0]
        for ax, proposal in zip(axes, shown):
            _draw_panel(ax, proposal, heights, ore_width)
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncols=min(len(labels), 4), fontsize=7.5)
        fig.suptitle(f"{label}: planned marker positions over the fitted IEZ")
        return fig


def design_figure(proposals, label: str, ore_width: float | None = None) -> bytes:
    """PNG bytes: one panel per proposal (``command.Proposal``: name, point, positions, ...)."""
    with matplotlib.rc_context(STYLE):
        return png_bytes(design_plot(proposals, label, ore_width))
