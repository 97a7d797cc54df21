"""``drawlab stope``: compute, store and write one scheme's stope design, draw it, say what it found.

Figures (matplotlib, Agg, no pyplot state): ``OUT/stope/stope_SCHEME_LAYOUT_sections.png``,
the section after each sublevel of the layout tracked (the ore left, the waste that
entered the ore body, the drawpoints and walls); with ``--search`` also
``..._front.png``, recovery against dilution of every layout tried, its Pareto front and
the best within the dilution limit. The maths is in ``pipeline.model.stope``.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import matplotlib
from matplotlib.lines import Line2D
import numpy as np
from sqlalchemy.orm import Session

from pipeline.core.errors import UserError
from pipeline.model.stope.layout import LayoutError, StopeLayout, load_layout
from pipeline.model.stope.scheme import StopeResult, compute, status_of
from pipeline.model.stope.search import Search, describe
from pipeline.model.stope.track import StopeRun
from pipeline.publish.figures import AXIS, OURS, PAPER, STYLE, new_figure, png_bytes
from pipeline.publish.forecast import parse_label
from pipeline.store.stope import (
    read_stope_inputs,
    stope_dataset,
    stope_figure_paths,
    stope_path,
    store_stope,
    write_stope_file,
)

ORE, WASTE = "#c8a03c", "#8c8c8c"


def load_layout_option(path: Path) -> StopeLayout:
    """The ``--layout`` file, validated; refusals as one-line UserErrors (``FILE: KEY: reason``)."""
    if not Path(path).is_file():
        raise UserError(f"--layout: {path} is not a file")
    try:
        return load_layout(path)
    except LayoutError as exc:
        raise UserError(f"{path}: {exc}") from None


def _walls(ax, lay: StopeLayout, z_lo: float, z_hi: float) -> None:
    z = np.array([z_lo, lay.top])
    for wall, name in ((lay.footwall, "footwall"), (lay.hanging_wall, "hanging wall")):
        ax.plot(wall.x(z), z, color="black", lw=1.0)
    poly = lay.ore_polygon()
    ax.plot([poly[3, 0], poly[2, 0]], [lay.top, lay.top], color="black", lw=0.8, ls="--")


def sections_figure(run: StopeRun, title: str) -> bytes:
    """One panel per sublevel: the material points left after it, ore and the waste inside the ore body."""
    lay, pts = run.layout, run.points
    n = lay.count
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    with matplotlib.rc_context(STYLE):
        fig = new_figure(3.0 * cols + 0.4, 3.4 * rows + 0.5)
        poly = lay.ore_polygon()
        pad = 0.6 * lay.width
        xlim = (poly[:, 0].min() - pad, poly[:, 0].max() + pad)
        ylim = (lay.bottom - 0.05 * (lay.top - lay.bottom), lay.top + 0.25 * (lay.top - lay.bottom))
        for k, snap in enumerate(run.positions):
            ax = fig.add_subplot(rows, cols, k + 1)
            ore = pts.ore[snap.index]
            inside = lay.is_ore(snap.x, snap.z)
            below = pts.z0[snap.index] < lay.levels[k]  # slices of the sublevels still to come: in place
            w = ~ore & inside  # waste that entered the ore body's space
            o = ore & (snap.mass > 0)
            ax.scatter(snap.x[o & below], snap.z[o & below], s=0.6, c=ORE, alpha=0.25, lw=0, rasterized=True)
            ax.scatter(snap.x[o & ~below], snap.z[o & ~below], s=0.6, c=ORE, lw=0, rasterized=True)
            ax.scatter(snap.x[w], snap.z[w], s=0.6, c=WASTE, lw=0, rasterized=True)
            _walls(ax, lay, ylim[0], ylim[1])
            dp = lay.drawpoints
            ax.plot(dp[:k + 1, 0], dp[:k + 1, 1], "v", color=AXIS, ms=5)
            if k + 1 < n:
                ax.plot(dp[k + 1:, 0], dp[k + 1:, 1], "v", color=AXIS, ms=5, mfc="none")
            ax.set_title(f"after sublevel {k + 1}: R {run.recovery_cum()[k]:.2f}, D {run.dilution_cum()[k]:.2f}",
                         fontsize=9)
            ax.set_xlim(*xlim)
            ax.set_ylim(*ylim)
            ax.set_aspect("equal")
            ax.set_xlabel(f"x [{lay.length_unit}]")
            if k % cols == 0:
                ax.set_ylabel(f"z [{lay.length_unit}]")
            if k == 0:
                handles = [Line2D([], [], ls="", marker="s", color=c, alpha=a, label=t) for c, a, t in (
                    (ORE, 1.0, "ore left"), (ORE, 0.25, "ore in place below"), (WASTE, 1.0, "waste in the ore body"))]
                handles.append(Line2D([], [], ls="", marker="v", color=AXIS, label="drawpoints (open: to come)"))
                ax.legend(handles=handles, loc="upper left", fontsize=7)
        fig.suptitle(title, fontsize=10.5, fontweight="bold")
        return png_bytes(fig)


def front_figure(found: Search, title: str) -> bytes:
    """Recovery against dilution of every layout searched: the Pareto front and the best within the limit."""
    c = found.candidates
    r = np.array([x.recovery for x in c])
    d = np.array([x.dilution for x in c])
    front = np.array([x.pareto for x in c])
    with matplotlib.rc_context(STYLE):
        fig = new_figure(6.0, 4.2)
        ax = fig.add_subplot(1, 1, 1)
        ax.scatter(d[~front], r[~front], s=14, c=PAPER, label="layouts tried")
        order = np.argsort(d[front])
        ax.plot(d[front][order], r[front][order], "-o", color=OURS, ms=4, label="Pareto front")
        ax.axvline(found.dilution_limit, color=AXIS, lw=0.8, ls="--", label=f"dilution limit {found.dilution_limit:g}")
        if found.best is not None:
            b = c[found.best]
            ax.plot([b.dilution], [b.recovery], "*", color=AXIS, ms=13, label="best: " + describe(b).split(":")[0])
        ax.set_xlabel("dilution over all sublevels")
        ax.set_ylabel("recovery over all sublevels")
        ax.set_title(title)
        ax.legend(loc="lower right", fontsize=7.5)
        return png_bytes(fig)


def figure_paths(out: Path, label: str, layout_name: str) -> tuple[Path, Path]:
    return stope_figure_paths(out, label, layout_name)


def stope_command(scheme: str, layout: Path, db: str | None, out: Path, *, do_search: bool, samples: int, seed: int,
                  echo=print) -> int:
    """``drawlab stope``: compute, store and write one scheme's stope; the exit status."""
    from pipeline.store import db as dbmod

    if samples < 0:
        raise UserError(f"--samples must be 0 or more, got {samples}")
    if not 0 <= seed < 2**31:
        raise UserError(f"--seed must be between 0 and {2**31 - 1}, got {seed}")
    label = parse_label(scheme)
    lay = load_layout_option(layout)
    engine = dbmod.make_engine(dbmod.resolve_url(db))
    try:
        dbmod.upgrade_to_head(engine)
        with Session(engine) as session:
            inputs = read_stope_inputs(session, label)
            res = compute(inputs, lay, do_search=do_search, samples=samples, seed=seed)
            figures = [np.asarray(f(), float) for f in (res.run.recovery_cum, res.run.dilution_cum)]
            if not all(np.isfinite(f).all() for f in figures):
                print(f"error: {label} on layout {lay.name}: the model gave no finite recovery or dilution; "
                      "nothing stored", file=sys.stderr)
                return 1
            store_stope(session, inputs, res, samples=samples, seed=seed)
            session.commit()
            status, message = status_of(inputs, res, samples)
        path = write_stope_file(stope_dataset(inputs, res), stope_path(out, label, lay.name))
        dbmod.checkpoint(engine)
    finally:
        engine.dispose()
    sections, front = figure_paths(out, label, lay.name)
    sections.write_bytes(sections_figure(res.run, f"{label} on {lay.name}: {res.layout.design_label()}"))
    if res.search is not None:
        front.write_bytes(front_figure(res.search, f"{label} on {lay.name}: {len(res.search.candidates)} layouts"))
    _say(echo, inputs.label, res, status, message, path, sections, front if res.search is not None else None)
    return 0


def _say(echo, label: str, res: StopeResult, status: str, message: str, path: Path, sections: Path,
         front: Path | None) -> None:
    run, lay = res.run, res.layout
    u = lay.length_unit
    echo(f"{label} on layout {res.file_layout.name} ({u}, scale 1:{lay.scale:g}): {lay.design_label()}; "
         f"ore in place {run.ore_in_place:.4g} {u}2")
    rc, dc, r, d = run.recovery_cum(), run.dilution_cum(), run.recovery(), run.dilution()
    band = res.bands.values if res.bands is not None else None
    for k, s in enumerate(run.sublevels):
        extra = ""
        if band is not None:
            extra = (f" (R {band['recovery_cum'][0, k]:.3f}-{band['recovery_cum'][2, k]:.3f}, "
                     f"D {band['dilution_cum'][0, k]:.3f}-{band['dilution_cum'][2, k]:.3f})")
        echo(f"  sublevel {s.index}: drew {s.stop:.4g} {u}2{'' if s.reached else ' (cap)'}, recovery {r[k]:.3f} "
             f"of its slice, dilution {d[k]:.3f}; so far recovery {rc[k]:.3f}, dilution {dc[k]:.3f}{extra}; "
             f"ore left {s.ore_left:.4g} {u}2 ({s.ore_left_footwall:.4g} on the footwall side)")
    echo(f"status {status}{': ' + message if message else ''}")
    echo(f"wrote {path}")
    echo(f"wrote {sections}")
    if front is not None:
        echo(f"wrote {front}")
