"""A multi-sublevel draw in the DEM twin: one stope section, drawpoints opened one after another.

The physical counterpart of ``drawlab stope`` (issue 27, docs/stope.md *Against physics*):
the same grains and contact law as the isolated tests of ``pipeline.labfiles.dem``, in a
container that holds an inclined ore body and its sublevels. LAMMPS does the physics; this
module sets the model up and reads the grains back, as ``dem.simulate_draw`` does.

Units and frame as in ``pipeline.labfiles.dem`` (lengths in d, times in sqrt(d/g); x
horizontal, y vertical), with the origin at the centre of sublevel 1's drawpoint on its
level. Sublevel k (k = 1 the highest) draws at level y_k = -(k - 1) H through an opening
of width W_dp centred ``offset`` horizontally from the footwall (x_k = y_k cot(theta)):

    footwall:       x = offset + y cot(theta)           (a rough wall of frozen grains)
    hanging wall:   x = offset - ore_width + y cot(theta)  (not a wall: waste lies beyond it)
    side wall:      x = offset - ore_width - hanging_side + y cot(theta)

Grains between the hanging wall and the footwall below ``top`` start as ore, every other
grain as waste (the caved hanging wall beyond it, the cover above). The bed is filled up to
``fill_height`` above sublevel 1 and rests on a floor ``sill`` below the lowest level.

The draw, sublevel by sublevel:

1. every grain whose centre lies below y_k is frozen (the unblasted ground under the
   sublevel, the same assumption as ``drawlab stope``: material below a drawpoint's level
   does not move while it draws); the grains above it are mobile and settle;
2. the drawpoint opens: the frozen grains under the opening (|x - x_k| < W_dp/2 + 1/2, less
   than ``hole_depth`` below y_k) are removed (the drift's development, ``sublevel`` 0), so
   the opening is W_dp wide between the grains at its edges, as in the isolated tests;
3. grains fall through it; a grain is drawn once its centre is ``exit_depth`` below y_k;
   the draw is weighed in steps of ``step_grains`` grains (a loader's buckets) and stops at
   the first step whose waste share reaches ``cutoff`` (or at a hang-up or the time limit);
4. the grains left in the opening stay; the next sublevel frees the slice between its
   level and this one, and everything settles onto its level before its drawpoint opens.

Pure in the sense of ``dem.simulate_draw``: frozen settings in, numpy arrays out, no files.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from pipeline.labfiles.dem import (Material, Progress, add_atoms, hex_fill, init_box, local_array, run_steps,
                                   settle, grain_state, wall_grain_line, open_lammps)

MOBILE, FROZEN, WALL = 1, 2, 3  # LAMMPS atom types: free grains, frozen ground, wall grains


@dataclass(frozen=True)
class StopeDrawSettings:
    """One multi-sublevel DEM draw. Lengths in d, times in sqrt(d/g)."""

    seed: int = 1
    material: Material = field(default_factory=Material)
    dip_deg: float = 55.0
    drawpoint_width: float = 8.0  # W_dp, as the isolated tests
    offset: float = 4.0  # drawpoint centre to footwall, horizontal (4: the footwall at the opening's edge)
    ore_width: float = 20.0  # horizontal, footwall to hanging wall
    hanging_side: float = 16.0  # waste beyond the hanging wall, horizontal, to the side wall
    interval: float = 16.0  # H, between sublevels' levels
    count: int = 3  # sublevels
    top: float = 16.0  # the ore's top above sublevel 1's level
    fill_height: float = 40.0  # the bed's levelled surface above sublevel 1's level
    sill: float = 3.0  # the floor this far below the lowest level
    cutoff: float = 0.5  # waste share of a step that stops a sublevel's draw
    step_grains: int = 30
    hole_depth: float = 2.2  # frozen grains this far under an opening are removed to open it
    exit_depth: float = 0.6  # a grain is drawn once its centre is this far below its level (in the hole:
    # a grain resting on the hole's floor has its centre at least hole_depth - 1.2 below)
    settle_ke: float = 1e-4
    settle_check: float = 1.0
    settle_max_time: float = 150.0
    check_interval: float = 0.1
    hangup_time: float = 30.0
    max_draw_time: float = 1500.0  # per sublevel

    @property
    def cot(self) -> float:
        return 1.0 / math.tan(math.radians(self.dip_deg)) if self.dip_deg < 90 else 0.0

    def level(self, k: int) -> float:
        """y_k of sublevel k (1-based)."""
        return -(k - 1) * self.interval

    def drawpoint_x(self, k: int) -> float:
        return self.level(k) * self.cot

    @property
    def bottom(self) -> float:
        return self.level(self.count) - self.sill

    @property
    def pour_top(self) -> float:
        """The poured lattice's top: a loose lattice (~0.63 solid) settles to ~0.82."""
        return self.bottom + (self.fill_height - self.bottom) * 1.45 + 3.0

    def walls(self) -> list[tuple[str, tuple[float, float, float, float]]]:
        """The container's wall segments, material on each one's left: side wall down, floor, footwall up."""
        y0, y1, c = self.bottom, self.pour_top + 5.0, self.cot
        xs = self.offset - self.ore_width - self.hanging_side
        return [("side wall", (xs + y1 * c, y1, xs + y0 * c, y0)),
                ("floor", (xs + y0 * c, y0, self.offset + y0 * c, y0)),
                ("footwall", (self.offset + y0 * c, y0, self.offset + y1 * c, y1))]

    def is_ore(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ore between the walls below the top, waste elsewhere (positions in d)."""
        fw = self.offset + y * self.cot
        return (x > fw - self.ore_width) & (x < fw) & (y < self.top)


@dataclass
class StopeDrawResult:
    """Per grain (the bed when sublevel 1 opened) and per sublevel; lengths in d."""

    settings: dict
    lammps_version: int
    ids: np.ndarray
    diameter: np.ndarray
    x0: np.ndarray
    y0: np.ndarray
    ore: np.ndarray  # bool, at the start
    sublevel: np.ndarray  # int: the sublevel that drew the grain, 0 development (opening), -1 never
    exit_rank: np.ndarray  # int: order in which its sublevel drew it (0-based), -1 not drawn
    drawpoint_x: np.ndarray
    drawpoint_y: np.ndarray
    stop_reason: list[str]  # per sublevel: "cut-off", "hang-up", "time limit"
    step_waste: list[list[float]]  # per sublevel: waste share of each step
    timings: dict = field(default_factory=dict)


def _wall_atoms(s: StopeDrawSettings):
    xs, ys = [], []
    for _, seg in s.walls():
        x, y = wall_grain_line(seg, 1.0, 1.0)
        xs.append(x)
        ys.append(y)
    x, y = np.concatenate(xs), np.concatenate(ys)
    return x, y, np.ones(x.size)


def _set_types(lmp, below: float) -> None:
    """Re-type grains (free ones below ``below`` frozen, frozen ones at or above it freed) and regroup."""
    typ = lmp.numpy.extract_atom("type")
    n = lmp.extract_global("nlocal")
    y = local_array(lmp, "x")[:, 1]
    t = typ[:n]
    grain = t != WALL
    t[grain & (y < below)] = FROZEN
    t[grain & (y >= below)] = MOBILE
    lmp.commands_list(["group mobile clear", f"group mobile type {MOBILE}",
                       "group frozen clear", f"group frozen type {FROZEN} {WALL}",
                       "velocity frozen set 0.0 0.0 0.0", "set group frozen omega 0.0 0.0 0.0"])


def _delete(lmp, ids: np.ndarray) -> None:
    if ids.size == 0:
        return
    lmp.command("group gone id " + " ".join(map(str, ids.tolist())))
    lmp.commands_list(["delete_atoms group gone compress no", "group gone clear"])


def simulate_stope_draw(s: StopeDrawSettings, progress: Progress | None = None) -> StopeDrawResult:
    """Fill, settle, level, then draw each sublevel in turn; see the module doc."""
    t_start = time.perf_counter()
    mat = s.material
    dt = mat.timestep()
    rng = np.random.default_rng(s.seed)
    segs = s.walls()
    bottom = s.bottom
    gx, gy, gd = hex_fill(segs, s.pour_top, mat, rng, y_bottom=bottom)
    wx, wy, wd = _wall_atoms(s)
    xs_all = np.concatenate([wx, [v for _, seg in segs for v in (seg[0], seg[2])]])
    top_box = s.pour_top + 30.0
    lmp = open_lammps()
    reasons, wastes, t_lammps = [], [], 0.0
    try:
        version = int(lmp.version())
        init_box(lmp, float(xs_all.min()) - 5.0, float(xs_all.max()) + 5.0, bottom - 10.0, top_box, mat, n_types=3)
        add_atoms(lmp, gx, gy, gd, np.full(gx.size, MOBILE), first_id=1)
        add_atoms(lmp, wx, wy, wd, np.full(wx.size, WALL), first_id=gx.size + 1)
        lmp.commands_list([f"group mobile type {MOBILE}", f"group frozen type {FROZEN} {WALL}",
                           "neigh_modify exclude group frozen frozen",
                           "fix integ mobile nve/sphere disc", "fix grav mobile gravity 1.0 vector 0.0 -1.0 0.0",
                           "fix frz frozen freeze", "fix e2d all enforce2d"])
        check = max(1, int(round(s.settle_check / dt)))
        max_settle = int(round(s.settle_max_time / dt))
        t, _, _ = settle(lmp, MOBILE, s.settle_ke, check, max_settle, "settle", progress)
        t_lammps += t
        lmp.commands_list([f"region above block INF INF {s.fill_height!r} INF INF INF",
                           "group above region above", "group level intersect above mobile",
                           "delete_atoms group level compress no"])
        t, _, _ = settle(lmp, MOBILE, s.settle_ke, check, max_settle, "level", progress)
        t_lammps += t

        st = grain_state(lmp)
        grains = st["type"] != WALL
        order = np.argsort(st["id"][grains])
        ids = st["id"][grains][order]
        x0, y0 = st["x"][grains][order, 0], st["x"][grains][order, 1]
        diam = 2.0 * st["radius"][grains][order]
        ore = s.is_ore(x0, y0)
        sub, rank = np.full(ids.size, -1, np.int64), np.full(ids.size, -1, np.int64)
        where = {int(g): i for i, g in enumerate(ids)}
        is_ore = dict(zip(ids.tolist(), ore.tolist()))
        chunk = max(1, int(round(s.check_interval / dt)))
        for k in range(1, s.count + 1):
            yk, xk = s.level(k), s.drawpoint_x(k)
            _set_types(lmp, yk)
            if k > 1:
                t, _, _ = settle(lmp, MOBILE, s.settle_ke, check, max_settle, f"sublevel {k} settle", progress)
                t_lammps += t
            st = grain_state(lmp)
            hole = ((st["type"] == FROZEN) & (np.abs(st["x"][:, 0] - xk) < 0.5 * s.drawpoint_width + 0.5)
                    & (st["x"][:, 1] > yk - s.hole_depth))
            dev = st["id"][hole]
            sub[[where[int(g)] for g in dev]] = 0
            _delete(lmp, dev)
            drawn, step, pre, n_draw, last_exit = [], [], True, 0, 0
            reason, max_steps = "time limit", int(round(s.max_draw_time / dt))
            while n_draw < max_steps:
                t_lammps += run_steps(lmp, chunk, pre)
                pre, n_draw = False, n_draw + chunk
                x, idl, typ = local_array(lmp, "x"), local_array(lmp, "id").astype(np.int64), local_array(lmp, "type")
                out = np.flatnonzero((typ == MOBILE) & (x[:, 1] < yk - s.exit_depth))
                if out.size:
                    o = out[np.lexsort((idl[out], x[out, 1]))]  # the deepest first, ties by id
                    drawn.extend(idl[o].tolist())
                    _delete(lmp, idl[o])
                    pre, last_exit = True, n_draw
                stop = False
                while not stop and len(drawn) >= (len(step) + 1) * s.step_grains:
                    bucket = drawn[len(step) * s.step_grains:(len(step) + 1) * s.step_grains]
                    step.append(1.0 - float(np.mean([is_ore[g] for g in bucket])))
                    stop = step[-1] >= s.cutoff
                if progress:
                    progress(f"sublevel {k}", len(drawn), 0)
                if stop:
                    reason = "cut-off"
                    break
                if (n_draw - last_exit) * dt > s.hangup_time:
                    reason = "hang-up"
                    break
            for r, g in enumerate(drawn):
                sub[where[g]], rank[where[g]] = k, r
            reasons.append(reason)
            wastes.append(step)
    finally:
        lmp.close()
    settings = asdict(s)
    settings["dt"] = dt
    return StopeDrawResult(
        settings=settings, lammps_version=version, ids=ids, diameter=diam, x0=x0, y0=y0, ore=ore,
        sublevel=sub, exit_rank=rank,
        drawpoint_x=np.array([s.drawpoint_x(k) for k in range(1, s.count + 1)]),
        drawpoint_y=np.array([s.level(k) for k in range(1, s.count + 1)]),
        stop_reason=reasons, step_waste=wastes,
        timings={"lammps": t_lammps, "total": time.perf_counter() - t_start})


def result_dataset(r: StopeDrawResult, d_m: float = 0.005):
    """The result as a CF netCDF-ready xarray Dataset, lengths in d (``d_m``: d in metres of the
    lab model), the layout benchmarks/stope_dem_compare.py reads."""
    import xarray as xr

    s = r.settings
    grain = {"x0": (r.x0, "starting x (after settling)", "d"), "y0": (r.y0, "starting height", "d"),
             "diameter": (r.diameter, "grain diameter", "d"), "ore": (r.ore.astype(np.int8), "1: ore, 0: waste", "1"),
             "drawn_by": (r.sublevel.astype(np.int32), "sublevel that drew it: 0 development, -1 never", "1"),
             "exit_rank": (r.exit_rank.astype(np.int32), "order within its sublevel's draw, -1 not drawn", "1")}
    data = {k: ("grain", v, {"long_name": n, "units": u}) for k, (v, n, u) in grain.items()}
    n_steps = max(len(w) for w in r.step_waste) if r.step_waste else 0
    waste = np.full((len(r.step_waste), n_steps), np.nan)
    for k, w in enumerate(r.step_waste):
        waste[k, :len(w)] = w
    data.update({
        "drawpoint_x": ("sublevel", r.drawpoint_x, {"long_name": "drawpoint centre x", "units": "d"}),
        "drawpoint_y": ("sublevel", r.drawpoint_y, {"long_name": "sublevel level", "units": "d"}),
        "stop_reason": ("sublevel", np.array(r.stop_reason, dtype=str), {"long_name": "why the draw stopped"}),
        "step_waste": (("sublevel", "step"), waste, {"long_name": f"waste share of each step of {s['step_grains']} grains",
                                                     "units": "1"}),
    })
    attrs = {"Conventions": "CF-1.10", "title": "DEM multi-sublevel draw (drawlab, LAMMPS GRANULAR)",
             "lammps_version": r.lammps_version, "d_m": float(d_m), "seconds": float(r.timings.get("total", 0.0))}
    for key in ("dip_deg", "drawpoint_width", "offset", "ore_width", "hanging_side", "interval", "top",
                "fill_height", "cutoff", "step_grains", "seed", "exit_depth", "hole_depth"):
        attrs[key] = s[key]
    attrs.update({f"material_{k}": v for k, v in s["material"].items()})
    ds = xr.Dataset({k: xr.Variable(d, v, a) for k, (d, v, a) in data.items()},
                    coords={"grain_id": ("grain", r.ids), "sublevel": np.arange(1, len(r.drawpoint_x) + 1)},
                    attrs=attrs)
    return ds
