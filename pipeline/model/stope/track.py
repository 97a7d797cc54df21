"""Lagrangian tracking of a stope's material through its sublevels' draws, in the fitted law.

A fine lattice of material points covers the section; each point stands for a square cell
of side ``h`` (its mass: the cell's area, per unit thickness) and is labelled ore or waste
by the layout. Sublevel by sublevel, highest first, in that sublevel's drawpoint frame
(the same law, its origin at the drawpoint):

- every point above the drawpoint's level has a discharged quantity Q0 (closed form,
  ``pipeline.model.theory.discharge``); drawing in increments dQ (``increments`` of them up
  to the sublevel's cap), a point whose ln Q0 falls below ln Q is drawn, counted ore or
  waste. Counting is by cells (``counting``), so the drawn amount per increment is smooth;
- the waste fraction of each increment decides the stop: the first Q at which it reaches
  the cut-off (linear between increments' midpoints), or the cap (the IEZ's top at 1.5
  times the ore's top above the drawpoint, as ``drawlab forecast``) if it never does;
- every point not drawn moves along its trace to where its remaining discharge is its old
  one minus what was drawn (``pipeline.model.theory.traces.drawn_funnel``). Moving by each
  increment in turn is the same as moving once by their sum (the draw is a translation in
  (trace, Q0), ``kinematics``), so the points move once per sublevel; each cell's shape is
  carried along by the map's deformation gradient, in closed form;
- the next sublevel (H lower, its drift ``offset`` from the footwall there) starts from
  these displaced points and the undisturbed ones of its own slice.

Mass balance, per increment: the cells' current area drawn against the area the law's IEZ
of Q gains in that frame (``exact_area``, by the forecast's quadrature) - the tracker's
error; and that area against the increment dQ - the law's own balance, 1 while the drawn
zone lies in zone A, less once it reaches zone B (docs/forecast.md).

Units: lengths in the layout's unit L (the mine's; ``mine_params`` scales the fit), masses
and areas in L**2 per unit thickness, drawn quantities in L**2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pipeline.model.forecast.areas import iez_areas
from pipeline.model.forecast.curve import DRAW_TOP
from pipeline.model.forecast.geometry import LENGTH_UNITS_M
from pipeline.model.stope.counting import cell_fraction, cumulative, spreads
from pipeline.model.stope.kinematics import Gradients, area_ratio, deformation, gradients
from pipeline.model.stope.layout import StopeLayout
from pipeline.model.theory import TwoZoneParams, iez_outline, log_apex_discharge, log_discharge
from pipeline.model.theory.traces import drawn_funnel

MARGIN_CELLS = 4  # cells kept around the region a pre-pass finds drawn
EDGE_CELLS = 1.5  # a drawn cell this close to the lattice's edge means the lattice was too small
PREPASS_COARSEN = 3
REFINE, REFINE_RADIUS = 4, 3  # cells within 3 cells of a drawpoint are split 4 x 4
RESOLVED_CELLS = 0  # judge the mass balance on increments that draw at least this many cells' area (0: all)
SPLIT_EDGE, SPLIT_MAX = 1.0, 8  # an untouched cell a draw would stretch beyond 1 h a side is split first (<= 8 a side)
REACH_MARGIN = 0.3  # ... if it lands where ln Q0 of the next sublevel is below its cap's + this
MAX_INCREMENTS = 20_000  # a sublevel's increments up to its cap, at most (the 4-sublevel example: 100-700) ...
TAIL_INCREMENTS = 2_000  # ... the last of them geometric up to the cap
_SPECK = np.array([[0.0, 1e12], [1.0, 1e12], [0.0, 1e12 + 1.0]])  # a polygon far above: IEZ areas only


def mine_params(params: TwoZoneParams, fit_unit: str, layout: StopeLayout) -> TwoZoneParams:
    """The fitted law in the layout's unit at the mine's size: lengths x scale (geometric similarity)."""
    return params.scaled(layout.scale * LENGTH_UNITS_M[fit_unit] / LENGTH_UNITS_M[layout.length_unit])


@dataclass(frozen=True)
class Box:
    """A lattice's extent [L]: cell edges at x_lo + j h and z_lo + i h."""

    x_lo: float
    x_hi: float
    z_lo: float
    z_hi: float
    h: float

    def grow(self, factor: float) -> "Box":
        dx, dz = factor * (self.x_hi - self.x_lo), factor * (self.z_hi - self.z_lo)
        return Box(self.x_lo - dx, self.x_hi + dx, self.z_lo, self.z_hi + 2 * dz, self.h)


@dataclass
class Points:
    """The material points: start, now, label, remaining mass [L**2] and cell shape (edges / h)."""

    x0: np.ndarray
    z0: np.ndarray
    x: np.ndarray
    z: np.ndarray
    ore: np.ndarray  # bool
    mass: np.ndarray
    e: np.ndarray  # (4, n): E11, E12, E21, E22; the cell's edges are h E[:, 0] and h E[:, 1]
    h: float
    side: np.ndarray  # sqrt of the cell's starting area, in h (1; 1 / REFINE next to a drawpoint; less if split)
    jacobian: np.ndarray  # current area per unit mass (1 until a point comes down through a z_l)

    @property
    def size(self) -> int:
        return self.x0.size


def cell_size(layout: StopeLayout, resolution: int | None = None) -> float:
    """h [L]: the ore's width at sublevel 1 over ``resolution``, fitted so H is a whole number of cells."""
    h = layout.width / (resolution or layout.resolution)
    if layout.count > 1:
        h = layout.interval / max(1, round(layout.interval / h))
    return h


def lattice(layout: StopeLayout, box: Box) -> Points:
    """Cell centres of ``box`` (edges aligned on the drawpoints' levels), labelled by the layout.

    Cells within REFINE_RADIUS cells of a drawpoint are split REFINE x REFINE: there the
    first increments draw a region a few cells across.
    """
    h = box.h
    nx = max(1, math.ceil((box.x_hi - box.x_lo) / h))
    nz = max(1, math.ceil((box.z_hi - box.z_lo) / h))
    xs = box.x_lo + (np.arange(nx) + 0.5) * h
    zs = box.z_lo + (np.arange(nz) + 0.5) * h
    z, x = (a.ravel() for a in np.meshgrid(zs, xs, indexing="ij"))
    near = np.zeros(x.size, bool)
    for dx, dz in layout.drawpoints:
        near |= (np.abs(x - dx) < REFINE_RADIUS * h) & (z > dz) & (z - dz < REFINE_RADIUS * h)
    size = np.ones(x.size)
    if near.any():
        r = REFINE
        off = (np.arange(r) + 0.5) / r - 0.5
        ox, oz = (a.ravel() for a in np.meshgrid(off * h, off * h, indexing="ij"))
        fx = (x[near][:, None] + ox).ravel()
        fz = (z[near][:, None] + oz).ravel()
        x, z = np.concatenate([x[~near], fx]), np.concatenate([z[~near], fz])
        size = np.concatenate([size[~near], np.full(fx.size, 1.0 / r)])
    n = x.size
    e = np.zeros((4, n))
    e[0] = e[3] = size
    return Points(x, z, x.copy(), z.copy(), layout.is_ore(x, z), (size * h) ** 2, e, h, size, np.ones(n))


def caps(layout: StopeLayout, params: TwoZoneParams) -> np.ndarray:
    """Each sublevel's largest draw [L**2]: the IEZ's top at DRAW_TOP x the ore's top above its drawpoint."""
    return np.exp(log_apex_discharge(DRAW_TOP * (layout.top - layout.levels), params))


def increment_of(layout: StopeLayout, params: TwoZoneParams) -> np.ndarray:
    """Each sublevel's draw increment dQ [L**2]: 1 / ``increments`` of the draw that brings the IEZ's
    top to DRAW_TOP x its own slice's height (sublevel 1: the ore's top, as ``drawlab forecast``)."""
    lo, hi = layout.slice_bounds().T
    return np.exp(log_apex_discharge(DRAW_TOP * (hi - lo), params)) / layout.increments


def cap_box(layout: StopeLayout, params: TwoZoneParams, h: float) -> Box:
    """A lattice holding every sublevel's IEZ at its cap (and the ore body), for the pre-pass."""
    dps = layout.drawpoints
    tops = DRAW_TOP * (layout.top - layout.levels)
    x_lo, x_hi = [], []
    for (x, z), top in zip(dps, tops):
        left, right = iez_outline(top, np.linspace(top * 1e-3, top, 400), params)
        x_lo.append(x + np.nanmin(left))
        x_hi.append(x + np.nanmax(right))
    poly = layout.ore_polygon()
    x_lo, x_hi = min(min(x_lo), poly[:, 0].min()), max(max(x_hi), poly[:, 0].max())
    z_hi = max(float(np.max(dps[:, 1] + tops)), layout.top)
    return _aligned(layout, x_lo - 2 * h, x_hi + 2 * h, layout.bottom, z_hi + 2 * h, h)


def _aligned(layout: StopeLayout, x_lo, x_hi, z_lo, z_hi, h) -> Box:
    """A box whose cell edges fall on sublevel 1's drawpoint (x) and every drawpoint level (z)."""
    x1 = float(layout.drawpoints[0, 0])
    x_lo = x1 - math.ceil((x1 - x_lo) / h) * h
    z_lo = layout.bottom + math.floor((z_lo - layout.bottom) / h + 1e-9) * h
    return Box(x_lo, x_hi, max(z_lo, layout.bottom), z_hi, h)


@dataclass(frozen=True)
class Snapshot:
    """The points left after a sublevel: which lattice points, where they are [L], their mass [L**2]."""

    index: np.ndarray
    x: np.ndarray
    z: np.ndarray
    mass: np.ndarray


@dataclass
class Sublevel:
    """One sublevel's draw. Masses and areas in L**2 per unit thickness; Q in L**2."""

    index: int  # 1 = highest
    drawpoint: tuple[float, float]
    cap: float
    drawn: np.ndarray  # Q at the end of each increment
    mass: np.ndarray  # mass drawn in each increment
    ore: np.ndarray  # ore mass drawn in each increment
    area: np.ndarray  # current area drawn in each increment (the cells' area now)
    exact_area: np.ndarray | None  # the area the law's IEZ gains in each increment (quadrature); None: not computed
    stop: float  # Q at the stop
    reached: bool  # whether the cut-off was reached before the cap
    ore_drawn: float
    waste_drawn: float
    area_drawn: float  # current area of what was drawn
    iez_area: float | None  # area of the law's IEZ of the stop, in this frame (None: not computed)
    slice_ore: float  # ore mass of this sublevel's own slice
    ore_available: float  # undrawn ore above the drawpoint at the start
    ore_left: float  # undrawn ore above the drawpoint at the end
    ore_left_footwall: float  # of which on the footwall side of the flow axis

    @property
    def waste_fraction(self) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.mass > 0, 1.0 - self.ore / np.where(self.mass > 0, self.mass, 1.0), np.nan)

    @property
    def total_drawn(self) -> float:
        return self.ore_drawn + self.waste_drawn


@dataclass
class StopeRun:
    """A layout drawn sublevel by sublevel. ``fates``: (count, n) mass drawn from each point by each sublevel."""

    layout: StopeLayout
    params: TwoZoneParams
    sublevels: list[Sublevel]
    ore_in_place: float  # ore mass of every slice (points' count)
    ore_area_exact: float  # the ore body's area (polygon)
    box: Box
    points: Points | None = None  # at the end (details)
    fates: np.ndarray | None = None  # (count, lattice points): mass drawn from each lattice cell by each sublevel
    positions: list[Snapshot] = field(default_factory=list)  # after each sublevel (details)
    edge_drawn: float = 0.0  # mass drawn from cells at the lattice's edge (should be 0)
    late_drawn: float = 0.0  # remnants of cells found drawn after all when moved (counted drawn)

    # --- per sublevel and cumulative figures -------------------------------------
    def recovery(self) -> np.ndarray:
        """Ore drawn by each sublevel over its own slice's ore (above 1 when it recovers ore left above)."""
        return np.array([s.ore_drawn / s.slice_ore if s.slice_ore > 0 else math.nan for s in self.sublevels])

    def dilution(self) -> np.ndarray:
        """Waste drawn over all drawn, per sublevel."""
        return np.array([s.waste_drawn / s.total_drawn if s.total_drawn > 0 else math.nan for s in self.sublevels])

    def recovery_cum(self) -> np.ndarray:
        ore = np.cumsum([s.ore_drawn for s in self.sublevels])
        return ore / np.cumsum([s.slice_ore for s in self.sublevels])

    def dilution_cum(self) -> np.ndarray:
        waste = np.cumsum([s.waste_drawn for s in self.sublevels])
        return waste / np.cumsum([s.total_drawn for s in self.sublevels])

    def metal_recovery_cum(self) -> np.ndarray | None:
        g_o, g_w = self.layout.ore_grade, self.layout.waste_grade
        if g_o is None or g_o == 0:
            return None
        ore = np.cumsum([s.ore_drawn for s in self.sublevels])
        waste = np.cumsum([s.waste_drawn for s in self.sublevels])
        return (ore * g_o + waste * g_w) / (np.cumsum([s.slice_ore for s in self.sublevels]) * g_o)

    def drawn_grade(self) -> np.ndarray | None:
        g_o, g_w = self.layout.ore_grade, self.layout.waste_grade
        if g_o is None:
            return None
        d = self.dilution()
        return (1.0 - d) * g_o + d * g_w

    def balance_error(self, min_cells: float = RESOLVED_CELLS) -> np.ndarray:
        """Per sublevel: the largest |area drawn / law's area - 1| over its increments up to the stop.

        Only increments whose law's area spans at least ``min_cells`` cells (0: every one):
        the first increments draw a region a few cells across next to the drawpoint, which
        no lattice of that cell size resolves. NaN where not computed.
        """
        out = []
        for s in self.sublevels:
            if s.exact_area is None:
                out.append(math.nan)
                continue
            upto = s.drawn <= s.stop * (1 + 1e-12)
            ok = upto & (np.nan_to_num(s.exact_area) > max(min_cells * self.box.h ** 2, 0.0))
            out.append(float(np.max(np.abs(s.area[ok] / s.exact_area[ok] - 1.0))) if ok.any() else math.nan)
        return np.array(out)

    def balance_at_stop(self) -> np.ndarray:
        """Per sublevel: |current area drawn up to the stop / the law's IEZ area there - 1| (NaN if not computed)."""
        return np.array([abs(s.area_drawn / s.iez_area - 1.0) if s.iez_area else math.nan for s in self.sublevels])

    def law_balance(self) -> np.ndarray:
        """Per sublevel: the law's IEZ area at the stop over the drawn Q (1 in zone A), NaN if not computed."""
        return np.array([s.iez_area / s.stop if s.iez_area is not None and s.stop > 0 else math.nan
                         for s in self.sublevels])


def _stop(q: np.ndarray, waste: np.ndarray, cutoff: float) -> tuple[float, bool]:
    """The first Q at which the increments' waste fraction reaches ``cutoff`` (linear between midpoints)."""
    hit = np.flatnonzero(np.nan_to_num(waste, nan=0.0) >= cutoff)
    if hit.size == 0:
        return float(q[-1]), False
    i = int(hit[0])
    if i == 0:
        return float(q[0]), True
    mid = q - 0.5 * np.diff(q, prepend=0.0)  # the increments' midpoints (they need not be equal)
    q0, q1, w0, w1 = mid[i - 1], mid[i], waste[i - 1], waste[i]
    return float(q0 + (cutoff - w0) / (w1 - w0) * (q1 - q0)), True


MAX_STRETCH = 2.0  # a cell's edge counts as at most this many h long (longer: a filament, no longer linear)


def _spread_of(g, e, h):
    """The cell's two spreads of ln Q0 [ln L**2]: h |grad ln Q0 . edge|, each edge at most MAX_STRETCH h.

    A cell drawn out into a filament (next to an earlier drawpoint) does not see ln Q0 as
    linear along its length; taken whole, its spread reaches far below its own ln Q0 and
    it is counted drawn too soon, so it counts as a cell of MAX_STRETCH h at most.
    """
    n1 = np.maximum(np.hypot(e[0], e[2]) / MAX_STRETCH, 1.0)
    n2 = np.maximum(np.hypot(e[1], e[3]) / MAX_STRETCH, 1.0)
    return spreads(h * (g.q_x * e[0] + g.q_z * e[2]) / n1, h * (g.q_x * e[1] + g.q_z * e[3]) / n2)


def _representatives(xf, zf, g, mu, a, b, ls, params, h):
    """Where what is left of each cell moves from [L], and ln Q0 and gradients there.

    A cell whose centre is not drawn moves from its centre. One whose centre is drawn but
    not all of it keeps a rim beyond the IEZ's boundary: it moves from the point of the
    cell (on the linear ln Q0) half way through that rim.
    """
    rx, rz = xf.copy(), zf.copy()
    gr = Gradients(*(v.copy() for v in g))
    part = np.flatnonzero(mu <= ls)
    if part.size:
        target = 0.5 * (ls + mu[part] + 0.5 * (a[part] + b[part]))
        shift = (target - mu[part]) / (g.q_x[part] ** 2 + g.q_z[part] ** 2)
        rx[part] += shift * g.q_x[part]
        rz[part] = np.maximum(rz[part] + shift * g.q_z[part], 1e-9 * h)
        gp = gradients(rx[part], rz[part], params)
        for name in Gradients._fields:
            getattr(gr, name)[part] = getattr(gp, name)
    return rx, rz, gr


def _share_drawn(ls: float, mu, a, b) -> np.ndarray:
    """The share of each cell whose ln Q0 (``mu``, spread ``a``, ``b``) lies within ln Q = ``ls``;
    0 where ln Q0 is not finite (a point the law never draws)."""
    finite = np.isfinite(mu)
    return np.where(finite, cell_fraction(ls, np.where(finite, mu, 0.0), a, b), 0.0)


def split_cells(pts: Points, ids: np.ndarray, m1: np.ndarray, m2: np.ndarray) -> np.ndarray:
    """Split whole cells ``ids`` m1 x m2 along their two edges, where they are now; returns the children's ids.

    Each child has the parent's label and Jacobian, 1 / (m1 m2) of its mass, and its place
    in the parent's start square and current parallelogram (to first order in the map: a
    lattice that fine would have put its cells there). The first child takes the parent's
    index (nothing was drawn from a whole cell, so its fates stay right); the others are
    appended to ``pts``.
    """
    n_child = m1 * m2
    parent = np.repeat(ids, n_child)
    first = np.concatenate([[0], np.cumsum(n_child)[:-1]])
    rank = np.arange(parent.size) - np.repeat(first, n_child)
    c1, c2 = np.repeat(m1, n_child), np.repeat(m2, n_child)
    u = (rank // c2 + 0.5) / c1 - 0.5  # the child's centre in the parent's edge coordinates
    v = (rank % c2 + 0.5) / c2 - 0.5
    h, side, ep = pts.h, pts.side[parent], pts.e[:, parent]
    child = dict(
        x0=pts.x0[parent] + h * side * u, z0=pts.z0[parent] + h * side * v,
        x=pts.x[parent] + h * (ep[0] * u + ep[1] * v), z=pts.z[parent] + h * (ep[2] * u + ep[3] * v),
        ore=pts.ore[parent], mass=pts.mass[parent] / (c1 * c2),
        e=np.array([ep[0] / c1, ep[1] / c2, ep[2] / c1, ep[3] / c2]),
        side=side / np.sqrt(c1 * c2), jacobian=pts.jacobian[parent])
    at_parent = rank == 0
    n0 = pts.size
    for name, value in child.items():
        arr = getattr(pts, name)
        arr[..., ids] = value[..., at_parent]
        setattr(pts, name, np.concatenate([arr, value[..., ~at_parent]], axis=-1))
    out = np.empty(parent.size, np.int64)
    out[at_parent] = ids
    out[~at_parent] = np.arange(n0, pts.size)
    return out


def _pieces(x, z, e, params: TwoZoneParams, reach: tuple[float, float, float] | None
            ) -> tuple[np.ndarray, np.ndarray]:
    """How many pieces along each edge a moved cell at (x, z) [L] with edges ``h e`` is split into.

    A cell longer than SPLIT_EDGE h a side, where the next sublevel may draw (ln Q0 below
    its cap's + REACH_MARGIN), is cut into pieces of at most SPLIT_EDGE h (at most SPLIT_MAX
    a side). (1, 1) where nothing is to split.
    """
    m1 = np.minimum(np.ceil(np.hypot(e[0], e[2]) / SPLIT_EDGE), SPLIT_MAX).astype(np.int64)
    m2 = np.minimum(np.ceil(np.hypot(e[1], e[3]) / SPLIT_EDGE), SPLIT_MAX).astype(np.int64)
    cand = np.flatnonzero(m1 * m2 > 1)
    if reach is not None and cand.size:
        nx, nz, log_cap = reach
        far = ~(np.nan_to_num(log_discharge(x[cand] - nx, z[cand] - nz, params), nan=np.inf) < log_cap + REACH_MARGIN)
        m1[cand[far]], m2[cand[far]] = 1, 1
    return m1, m2


def _move(pts: Points, ids, xf, zf, g, mu, a, b, rem, ls: float, stop: float, params: TwoZoneParams,
          dx: float, dz: float, whole: np.ndarray | None = None, reach: tuple[float, float, float] | None = None
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Move what is left of cells ``ids`` by the draw of ``stop`` and carry their shapes along.

    ``whole``: which of them the draw did not touch (None: split nothing). Such a cell that
    the move would stretch beyond SPLIT_EDGE h (coming down through z_l, where the law
    inflates area up to tens of times, or drawn out past the drawpoint) is split first
    (``_pieces``, ``split_cells``) and its children moved one by one: ln Q0, and the
    Jacobian, vary across so large a cell, and the next sublevel would take it in lumps.
    A child that reaches into the IEZ is drawn (late). Rims (cells partly drawn) are not
    split: what was counted drawn of them would have to be placed among the children.

    Returns, per cell of ``ids``, the mass found drawn after all (a rim the linear cell put
    beyond the IEZ's boundary, whose representative point the draw takes), which the caller
    counts drawn; and the ids of split cells' appended children, what was drawn of each and
    their Jacobians before the move (what was drawn of them had that area).
    """
    rx, rz, gr = _representatives(xf, zf, g, mu, a, b, ls, params, pts.h)
    xn, zn = drawn_funnel(rx, rz, stop, params)
    gone = ~np.isfinite(xn) | ~np.isfinite(zn) | (gr.log_q0 <= ls)
    ok = ~gone
    xn, zn = xn[ok], zn[ok]
    gn = gradients(xn, zn, params)
    g_ok = Gradients(*(v[ok] for v in gr))
    f = deformation(g_ok, gn, ls)
    e = pts.e[:, ids[ok]]
    e_new = np.array([f[0] * e[0] + f[1] * e[2], f[0] * e[1] + f[1] * e[3],
                      f[2] * e[0] + f[3] * e[2], f[2] * e[1] + f[3] * e[3]])
    late = np.where(gone, rem, 0.0)
    split = np.zeros(ids.size, bool)
    if whole is not None:
        m1, m2 = _pieces(xn + dx, zn + dz, e_new, params, reach)
        split[ok] = whole[ok] & (m1 * m2 > 1)  # a rim (partly drawn) stays whole: see docs/stope.md
        keep = ~split[ok]
        e_new, xn, zn, m1, m2 = e_new[:, keep], xn[keep], zn[keep], m1[~keep], m2[~keep]
        gn, g_ok = Gradients(*(v[keep] for v in gn)), Gradients(*(v[keep] for v in g_ok))
    w = ids[ok & ~split]
    pts.jacobian[w] *= area_ratio(g_ok, gn, ls)
    pts.e[:, w] = e_new
    pts.x[w], pts.z[w] = xn + dx, zn + dz
    pts.mass[ids] = np.where(ok, rem, 0.0)
    if not split.any():
        return late, np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
    kids = split_cells(pts, ids[split], m1, m2)
    jac_before = pts.jacobian[kids].copy()
    xc, zc = pts.x[kids] - dx, pts.z[kids] - dz
    gc = gradients(xc, zc, params)
    mc = np.where(np.isfinite(gc.log_q0), gc.log_q0, np.inf)
    ac, bc = _spread_of(gc, pts.e[:, kids], pts.h)
    frac = _share_drawn(ls, mc, ac, bc)
    took = pts.mass[kids] * frac  # a child can reach into the IEZ where its parent, taken as linear, did not
    rem_c = pts.mass[kids] - took
    kid_late, _, _, _ = _move(pts, kids, xc, zc, gc, mc, ac, bc, rem_c, ls, stop, params, dx, dz)
    kid_late += took
    first = np.isin(kids, ids)  # the children that kept their parents' ids report through ``late``
    late[np.flatnonzero(split)] = kid_late[first]
    return late, kids[~first], kid_late[~first], jac_before[~first]


def _in_slice(pts: Points, layout: StopeLayout, k: int) -> np.ndarray:
    """The ore cells of sublevel ``k``'s own slice (0-based; the highest reaches up to the top)."""
    lo, hi = layout.slice_bounds()[k]
    return pts.ore & (pts.z0 >= lo) & ((pts.z0 < hi) if k else True)


def draw_sublevel(pts: Points, layout: StopeLayout, params: TwoZoneParams, k: int, cap: float, dq: float, *,
                  exact: bool, move: bool, next_cap: float | None = None) -> tuple[Sublevel, float, np.ndarray]:
    """Draw sublevel ``k`` (0-based) from ``pts`` in place, in increments ``dq`` up to ``cap`` [L**2].

    Returns its record, the mass of rims found drawn when moved (counted drawn), and the
    mass drawn from each point (``pts.size`` of them after the move: cells split before
    moving append their children).
    """
    dx, dz = (float(v) for v in layout.drawpoints[k])
    in_slice = _in_slice(pts, layout, k)
    slice_ore = float(np.sum(pts.mass[in_slice]))  # nothing of it drawn yet
    idx = np.flatnonzero((pts.mass > 0) & (pts.z > dz))
    xf, zf = pts.x[idx] - dx, pts.z[idx] - dz
    g = gradients(xf, zf, params)
    a, b = _spread_of(g, pts.e[:, idx], pts.h)
    mass, ore, jac = pts.mass[idx], pts.ore[idx], pts.jacobian[idx]
    n = max(2, math.ceil(cap / dq - 1e-9))
    if n <= MAX_INCREMENTS:
        q = np.minimum(dq * np.arange(1, n + 1), cap)
    else:  # a cap far beyond the slice's draw (a wild sample): the usual steps first, then geometric ones
        lin = MAX_INCREMENTS - TAIL_INCREMENTS
        q = np.concatenate([dq * np.arange(1, lin + 1), np.geomspace(dq * lin, cap, TAIL_INCREMENTS + 1)[1:]])
    lv = np.log(q)
    finite = np.isfinite(g.log_q0)
    mu = np.where(finite, g.log_q0, np.inf)
    m_cum, o_cum, a_cum = cumulative(lv, np.where(finite, mu, 1e300), a, b, [mass, mass * ore, mass * jac])
    m_inc, o_inc, a_inc = (np.diff(c, prepend=0.0) for c in (m_cum, o_cum, a_cum))
    with np.errstate(invalid="ignore", divide="ignore"):
        waste = np.where(m_inc > 0, 1.0 - o_inc / np.where(m_inc > 0, m_inc, 1.0), np.nan)
    stop, reached = _stop(q, waste, layout.cutoff)
    ls = math.log(stop)
    frac = _share_drawn(ls, mu, a, b)
    took = mass * frac
    ore_available = float(np.sum(mass[ore]))
    remaining = mass - took
    live = remaining > 1e-12 * pts.h * pts.h
    took = np.where(live, took, mass)
    remaining = np.where(live, remaining, 0.0)
    late = np.zeros(idx.size)
    pts.mass[idx] = remaining
    kids, kid_took, kid_jac = np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
    if move and live.any():
        j = np.flatnonzero(live)
        whole = reach = None  # the last sublevel's move is only shown: nothing to split for
        if next_cap is not None:
            nx, nz = (float(v) for v in layout.drawpoints[k + 1])
            reach = (nx, nz, math.log(next_cap))
            whole = (took[j] == 0.0) & (mass[j] >= (1.0 - 1e-9) * (pts.side[idx[j]] * pts.h) ** 2)  # else a rim
        late[j], kids, kid_took, kid_jac = _move(pts, idx[j], xf[j], zf[j], Gradients(*(v[j] for v in g)), mu[j], a[j],
                                        b[j], remaining[j].copy(), ls, stop, params, dx, dz, whole=whole,
                                        reach=reach)
        took = took + late
    drawn_from = np.zeros(pts.size)  # per point (split cells' children included)
    drawn_from[idx] = took
    drawn_from[kids] = kid_took
    ore_drawn = float(np.sum(took[ore]) + np.sum(kid_took[pts.ore[kids]]))
    waste_drawn = float(np.sum(took[~ore]) + np.sum(kid_took[~pts.ore[kids]]))
    area_drawn = float(np.sum(took * jac) + np.sum(kid_took * kid_jac))
    left = (pts.mass > 0) & pts.ore & (pts.z0 >= dz)
    ore_left = float(np.sum(pts.mass[left]))
    s_now = pts.x - dx - np.maximum(pts.z - dz - params.z_l, 0.0) * params.cot_dip
    ore_left_fw = float(np.sum(pts.mass[left & (s_now > 0)]))
    exact_area = iez_area = None
    if exact:  # the law's IEZ area at each increment up to the stop, and at the stop
        upto = int(np.searchsorted(q, stop * (1 + 1e-12), side="right")) + 1
        full = iez_areas(np.append(lv[:upto], ls), _SPECK, params, derivatives=False).iez
        exact_area = np.full(q.size, np.nan)
        exact_area[:min(upto, q.size)] = np.diff(full[:-1], prepend=0.0)[:min(upto, q.size)]
        iez_area = float(full[-1])
    rec = Sublevel(k + 1, (dx, dz), float(cap), q, m_inc, o_inc, a_inc, exact_area, stop, reached, ore_drawn,
                   waste_drawn, area_drawn, iez_area, slice_ore, ore_available, ore_left, ore_left_fw)
    return rec, float(np.sum(late) + np.sum(kid_took)), drawn_from


def _edge_mass(pts: Points, box: Box, fates: np.ndarray) -> float:
    """Mass drawn from cells within EDGE_CELLS of the box's left, right or top edge."""
    e = EDGE_CELLS * box.h
    edge = (pts.x0 < box.x_lo + e) | (pts.x0 > box.x_hi - e) | (pts.z0 > box.z_hi - e)
    return float(np.sum(fates[:, edge]))


def track(layout: StopeLayout, params: TwoZoneParams, box: Box, *, exact: bool = False, details: bool = False,
          cap: np.ndarray | None = None, split: bool = False, keep: np.ndarray | None = None) -> StopeRun:
    """Draw every sublevel of ``layout`` in turn on the lattice ``box`` (the law ``params`` in L).

    ``keep``: track only these cells of the lattice (a mask), for recovery and dilution alone:
    each cell's fate depends on nothing but its own start, so the others are left out
    exactly, as long as none of them would be drawn. The slices' ore is the whole
    lattice's; ``fates`` is returned (of the kept cells), the ore left is of those only.

    ``split``: split the cells a sublevel's draw would stretch, where the next one may draw
    them (``_move``): the per-increment mass balance of the lower sublevels then holds to
    0.5 % at the default resolution, at about seven times the points (docs/stope.md).
    """
    if keep is not None and split:
        raise ValueError("track: keep and split exclude each other (split cells append children to the fates)")
    pts = lattice(layout, box)
    ore_in_place = float(np.sum(pts.mass[pts.ore]))
    slice_ores = None
    if keep is not None:  # the cells are independent: the others' fates are their own (none)
        slice_ores = [float(np.sum(pts.mass[_in_slice(pts, layout, k)])) for k in range(layout.count)]
        pts = Points(*(v[..., keep] if isinstance(v, np.ndarray) else v for v in
                       (pts.x0, pts.z0, pts.x, pts.z, pts.ore, pts.mass, pts.e, pts.h, pts.side, pts.jacobian)))
    cap = caps(layout, params) if cap is None else cap
    dq = increment_of(layout, params)
    rows = []
    subs, positions, late = [], [], 0.0
    for k in range(layout.count):
        rec, lt, row = draw_sublevel(pts, layout, params, k, float(cap[k]), float(dq[k]), exact=exact,
                                     move=details or k + 1 < layout.count,
                                     next_cap=float(cap[k + 1]) if split and k + 1 < layout.count else None)
        rows.append(row)
        subs.append(rec)
        late += lt
        if details:
            alive = pts.mass > 0
            positions.append(Snapshot(np.flatnonzero(alive), pts.x[alive], pts.z[alive], pts.mass[alive]))
    from pipeline.model.forecast.geometry import polygon_area

    fates = np.zeros((layout.count, pts.size))  # split cells' children appended along the way
    for k, row in enumerate(rows):
        fates[k, :row.size] = row
    if slice_ores is not None:
        for rec, ore in zip(subs, slice_ores):
            rec.slice_ore = ore

    return StopeRun(layout, params, subs, ore_in_place, polygon_area(layout.ore_polygon()), box,
                    pts if details else None, fates if details or keep is not None else None, positions,
                    _edge_mass(pts, box, fates), late)


def drawn_box(run_fates: np.ndarray, pts_x0: np.ndarray, pts_z0: np.ndarray, layout: StopeLayout, h: float,
              margin: float) -> Box:
    """The box around the cells anything was drawn from, ``margin`` [L] wider, aligned for a lattice of ``h``."""
    drawn = run_fates.sum(axis=0) > 0
    x, z = pts_x0[drawn], pts_z0[drawn]
    poly = layout.ore_polygon()  # the whole ore body, drawn or not: the ore in place
    return _aligned(layout, min(float(x.min()) - margin, poly[:, 0].min()),
                    max(float(x.max()) + margin, poly[:, 0].max()), layout.bottom,
                    max(float(z.max()) + margin, layout.top), h)


def planned_box(layout: StopeLayout, params: TwoZoneParams, resolution: int | None = None) -> Box:
    """The lattice ``run_layout`` starts from: a coarse pre-pass's drawn region with a margin."""
    h = cell_size(layout, resolution)
    coarse = cell_size(layout, max(4, (resolution or layout.resolution) // PREPASS_COARSEN))
    pre = track(layout, params, cap_box(layout, params, coarse), details=True)
    return drawn_box(pre.fates, pre.points.x0, pre.points.z0, layout, h, MARGIN_CELLS * coarse)


def run_layout(layout: StopeLayout, params: TwoZoneParams, *, resolution: int | None = None, exact: bool = True,
               details: bool = True, box: Box | None = None, split: bool = True) -> StopeRun:
    """Track ``layout``: a coarse pre-pass finds the region drawn, the run covers it with a margin.

    If the run still draws from its lattice's edge, the lattice grows (at most three times)
    and ``edge_drawn`` says what was drawn from the edge of the last one.
    """
    box = planned_box(layout, params, resolution) if box is None else box
    for _ in range(4):
        run = track(layout, params, box, exact=exact, details=True, split=split)
        if run.edge_drawn <= 1e-9 * max(run.ore_in_place, 1e-300):
            break
        box = box.grow(0.25)
    if not details:
        run.points, run.fates, run.positions = None, None, []
    return run
