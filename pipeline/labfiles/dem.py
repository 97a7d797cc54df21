"""Quasi-2-D granular (DEM) isolated draw tests run by LAMMPS: ``drawlab simulate --engine dem``.

LAMMPS (its GRANULAR package, from the PyPI package ``lammps`` with its ``mpi`` extra) does
all of the physics: contact forces and time integration. This module only sets a model up
through LAMMPS's Python API, runs it in chunks and reads the grains back as numpy arrays.
``simulate_draw`` and ``heap_test`` are pure functions of frozen settings dataclasses: no
global state, no input or output files (LAMMPS is started with ``-log none -screen none
-nocite``, so it writes nothing into the working folder either). Progress goes to an
optional callback ``progress(phase, done, total)``. Ctrl-C: ``KeyboardInterrupt`` propagates
(LAMMPS returns to Python between chunks of at most ``settle_check`` time units), after
the LAMMPS instance is closed; ``pipeline.labfiles.dem_folders`` writes nothing half.
docs/dem.md describes the model, its parameters and what was measured.

Units (LAMMPS ``units lj``, every number in this module): length = the mean grain
diameter d, time = sqrt(d/g), mass = m_d, the mass of a disc of diameter d. So gravity is
1, a disc of diameter D has mass D**2 (areal density 4/pi), and stiffnesses are in
m_d g / d.

Frame: x horizontal, y vertical (LAMMPS's 2-D plane is x-y; y is drawlab's z). The origin
is the centre of the drawpoint, on the floor. The drawpoint is the opening
-W_dp/2 < x < W_dp/2 of the floor y = 0.

Geometry (the same convention as drawlab's forecast default, docs/forecast.md): the ore
body leans towards +x as it rises. The **footwall** is the wall the ore rests on, on the
+x side: a straight rigid rough wall that rises from the floor at x_f = W_dp/2 +
footwall_offset (by default the drawpoint's right edge) at the dip angle theta,

    footwall:      x = x_f + y cot(theta),   the material on the side x < x_f + y cot(theta)

so grains lie on it and slide down it into the drawpoint. The **hanging wall** is either
absent (``ore_width=None``: the hanging-wall side is the same granular material up to a
vertical box wall at x = -left_extent, like caved waste) or parallel to the footwall at a
horizontal distance ``ore_width``:

    hanging wall:  x = x_f - ore_width + y cot(theta),  the material on the side x > that

Walls are made either of rows of frozen grains (``walls="grains"``, the default and the
faster: touching discs of diameter 1 whose surface is the wall line, rough by their
bumps; not time-integrated; ``fix freeze``) or of LAMMPS granular region walls
(``walls="region"``: ``fix wall/gran/region`` on block/prism regions; flat with Coulomb
friction).
"""

from __future__ import annotations

import ctypes
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Callable

import numpy as np

from pipeline.core.errors import UserError

#: progress(phase, done, total): "settle"/"level" (steps run of at most total), "draw"
#: (grains out of the target), "heap settle"/"heap" (steps run of at most total)
Progress = Callable[[str, int, int], None]

#: What to install when LAMMPS, its MPI library or its GRANULAR package is missing.
INSTALL_HINT = 'pip install -e ".[dem]"'


class DemUnavailable(UserError):
    """LAMMPS (with MPI and its GRANULAR package) cannot be loaded; the message is one line
    naming the extra to install (a UserError: the command line shows it as ``error: ...``)."""


# --------------------------------------------------------------------------------------
# Settings and results
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Material:
    """Grains and their contact law (pair_style granular), in d, m_d and sqrt(d/g)."""

    d_min: float = 0.8  # diameters uniform in [d_min, d_max] (mean 1 = d)
    d_max: float = 1.2
    kn: float = 5000.0  # normal spring (hooke), m_d g / d: static overlap ~1 % d at 50 d depth
    restitution: float = 0.3  # normal coefficient of restitution (damping coeff_restitution)
    kt_over_kn: float = 2.0 / 7.0  # tangential spring kt = kt_over_kn * kn (linear_history)
    tangential_damping: float = 0.5  # tangential dashpot as a fraction of the normal one
    friction: float = 0.5  # Coulomb friction mu, grain-grain and grain-wall
    rolling_friction: float = 0.15  # rolling resistance mu_r (rolling sds)
    kr_over_kn: float = 2.0 / 7.0  # rolling spring kr = kr_over_kn * kn
    rolling_damping: float = 10.0  # rolling dashpot gamma_r, m_d sqrt(g/d)
    steps_per_contact: float = 25.0  # time step = shortest contact duration / this
    skin: float = 0.3  # neighbour list skin, d

    def contact_time(self) -> float:
        """Duration of the shortest (lightest) binary contact: two d_min grains, linear spring-dashpot."""
        m_eff = 0.5 * self.d_min**2
        ln_e = math.log(self.restitution)
        return math.sqrt(m_eff / self.kn) * math.sqrt(math.pi**2 + ln_e**2)

    def timestep(self) -> float:
        return self.contact_time() / self.steps_per_contact

    def pair_model(self) -> str:
        """The contact model as pair_coeff / fix wall/gran take it."""
        kt, kr = self.kt_over_kn * self.kn, self.kr_over_kn * self.kn
        return (f"hooke {self.kn!r} {self.restitution!r} "
                f"tangential linear_history {kt!r} {self.tangential_damping!r} {self.friction!r} "
                f"rolling sds {kr!r} {self.rolling_damping!r} {self.rolling_friction!r} "
                f"damping coeff_restitution limit_damping")


@dataclass(frozen=True)
class DrawSettings:
    """One isolated draw test. Lengths in d, times in sqrt(d/g)."""

    seed: int = 1
    material: Material = field(default_factory=Material)
    # geometry
    dip_deg: float = 55.0  # footwall dip from horizontal
    drawpoint_width: float = 8.0  # W_dp: opening of the floor, centred on x = 0 (at 6 d discs arch: hang-ups)
    footwall_offset: float = 0.0  # footwall foot at x_f = W_dp/2 + this
    ore_width: float | None = None  # hanging wall at this horizontal distance from the footwall; None: none
    left_extent: float = 40.0  # vertical box wall at x = -left_extent (when there is no hanging wall)
    fill_height: float = 50.0  # the bed is levelled to this height
    walls: str = "grains"  # "grains" (rows of frozen grains) or "region" (fix wall/gran/region)
    # settling
    settle_ke: float = 1e-4  # settled when the kinetic energy per grain is below this, m_d g d
    settle_check: float = 1.0  # time between checks while settling
    settle_max_time: float = 150.0  # give up settling (and go on) after this time
    # draw
    draw_fraction: float | None = 0.3  # stop when this share of the grains has been drawn ...
    draw_count: int | None = None  # ... or this many (takes precedence when given)
    exit_depth: float = 2.0  # a grain counts as drawn once its centre is this far below the floor
    check_interval: float = 0.1  # time between exit checks (the resolution of exit times)
    hangup_time: float = 30.0  # stop (a hang-up) when nothing has come out for this long
    max_draw_time: float = 3000.0
    overlap_every: int = 25  # measure overlaps every this many exit checks

    def target_count(self, n_grains: int) -> int:
        if self.draw_count is not None:
            return min(int(self.draw_count), n_grains)
        return int(round((self.draw_fraction or 0.0) * n_grains))


@dataclass
class DrawResult:
    """What a draw test gives: plain numpy arrays (lengths in d, times in sqrt(d/g))."""

    settings: dict  # every setting (asdict of DrawSettings), plus the derived time step
    lammps_version: int
    ids: np.ndarray  # int64, the grains in the model when the drawpoint was opened
    diameter: np.ndarray  # of those grains, d
    x0: np.ndarray  # their positions after levelling and settling, before opening
    y0: np.ndarray
    exit_id: np.ndarray  # int64, grain ids in the order they came out
    exit_step: np.ndarray  # int64, LAMMPS time step of the check at which each was found out
    exit_time: np.ndarray  # time since opening of that check
    wall_segments: np.ndarray  # (n, 4) x0 y0 x1 y1 of each wall segment, material on its left
    wall_names: list[str]
    wall_grains: np.ndarray  # (n, 3) x y diameter of the frozen wall grains ("grains" walls; else empty)
    dt: float
    contact_time: float
    max_overlap_settled: float  # largest overlap after settling, fraction of d
    mean_overlap_settled: float  # mean overlap of the contacts after settling, fraction of d
    max_overlap_draw: float  # largest overlap seen at the overlap checks of the draw
    packing_fraction: float  # solid area fraction of the settled bed (interior window)
    stop_reason: str  # "target", "hang-up" or "time limit"
    settled: bool  # both settling phases reached settle_ke before settle_max_time
    timings: dict  # seconds: settle, draw (LAMMPS runs), python (the rest)
    steps: dict  # LAMMPS time steps run: settle, draw


@dataclass(frozen=True)
class HeapSettings:
    """Angle of repose by the fixed-funnel method: grains run out of a small silo through an
    orifice onto a flat rough floor until the heap's apex reaches the orifice and chokes it."""

    seed: int = 1
    material: Material = field(default_factory=Material)
    orifice_height: float = 12.0  # height of the silo's floor (and orifice) above the heap's floor
    orifice_width: float = 8.0  # as the drawpoint: narrower orifices arch
    silo_width: float = 16.0
    silo_fill: float = 32.0  # height of the grains in the silo (must hold more than the heap)
    floor_half_width: float = 40.0  # the heap floor spans |x| < this; grains falling off it are deleted
    settle_ke: float = 1e-4
    check: float = 1.0
    max_time: float = 200.0


@dataclass
class HeapResult:
    angle_deg: float  # mean of the two flanks
    left_deg: float
    right_deg: float
    heap_height: float
    profile_x: np.ndarray  # free surface of the heap: bin centres and surface heights
    profile_y: np.ndarray
    n_grains: int
    lammps_version: int
    seconds: float


# --------------------------------------------------------------------------------------
# LAMMPS session
# --------------------------------------------------------------------------------------


def _preload_mpi() -> None:
    """Make the MPICH library of the ``mpich`` wheel visible to liblammps.so.

    liblammps.so needs libmpi.so.12; the ``mpich`` wheel (the ``lammps[mpi]`` extra)
    puts it in ``<venv>/lib``, which is on neither liblammps's RPATH nor the loader's path.
    Loading it once with RTLD_GLOBAL before LAMMPS is loaded satisfies the dependency,
    so nobody has to set LD_LIBRARY_PATH. Harmless when it is already loaded or missing
    (then opening LAMMPS reports it).
    """
    for prefix in dict.fromkeys([sys.prefix, sys.base_prefix, os.path.dirname(os.path.dirname(sys.executable))]):
        path = os.path.join(prefix, "lib", "libmpi.so.12")
        if os.path.exists(path):
            ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
            return


def open_lammps():
    """A new serial LAMMPS instance that writes no files, or DemUnavailable with a one-line reason."""
    try:
        from lammps import lammps
    except ImportError as exc:
        name = getattr(exc, "name", None) or "lammps"
        raise DemUnavailable(f"--engine dem needs the optional 'dem' extra ({name} is not installed): "
                             f"{INSTALL_HINT}") from None
    _preload_mpi()
    try:
        lmp = lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    except OSError as exc:
        raise DemUnavailable(f"--engine dem: LAMMPS cannot be loaded ({exc}); the optional 'dem' extra brings "
                             f"it with the MPICH library it links to: {INSTALL_HINT}") from None
    if not lmp.has_package("GRANULAR"):
        lmp.close()
        raise DemUnavailable("--engine dem: this LAMMPS build lacks the GRANULAR package (pair_style granular); "
                             f"the optional 'dem' extra brings one that has it: {INSTALL_HINT}")
    return lmp


def lammps_version() -> int:
    """The LAMMPS version (as YYYYMMDD), or DemUnavailable: a check before anything is written."""
    lmp = open_lammps()
    try:
        return int(lmp.version())
    finally:
        lmp.close()


def local_array(lmp, name: str) -> np.ndarray:
    """A copy of a per-atom array of this (serial) process."""
    n = lmp.extract_global("nlocal")
    return np.array(lmp.numpy.extract_atom(name)[:n])


def grain_state(lmp) -> dict[str, np.ndarray]:
    return {"id": local_array(lmp, "id").astype(np.int64), "type": local_array(lmp, "type"),
            "x": local_array(lmp, "x")[:, :2], "v": local_array(lmp, "v")[:, :2],
            "omega": local_array(lmp, "omega")[:, 2], "radius": local_array(lmp, "radius"),
            "rmass": local_array(lmp, "rmass")}


def _kinetic_energy_per_grain(s: dict, mobile: np.ndarray) -> float:
    m, r = s["rmass"][mobile], s["radius"][mobile]
    if m.size == 0:
        return 0.0
    trans = 0.5 * m * np.sum(s["v"][mobile] ** 2, axis=1)
    rot = 0.5 * (0.5 * m * r**2) * s["omega"][mobile] ** 2  # disc: I = m r^2 / 2
    return float(np.sum(trans + rot) / m.size)


def init_box(lmp, xlo, xhi, ylo, yhi, material: Material, n_types: int = 3) -> None:
    lmp.commands_list([
        "units lj", "dimension 2", "atom_style sphere", "atom_modify map array",
        "boundary f f p", "comm_modify vel yes",
        f"region box block {xlo!r} {xhi!r} {ylo!r} {yhi!r} -0.5 0.5",
        f"create_box {n_types} box",
        f"neighbor {material.skin!r} bin", "neigh_modify delay 0 every 1 check yes",
        "pair_style granular", f"pair_coeff * * {material.pair_model()}",
        f"timestep {material.timestep()!r}",
        "thermo 0",
    ])


def add_atoms(lmp, x: np.ndarray, y: np.ndarray, diameter: np.ndarray, types: np.ndarray, first_id: int) -> None:
    """Create discs at (x, y) with the given diameters (mass D**2: areal density 4/pi) and types."""
    n = x.size
    ids = np.arange(first_id, first_id + n, dtype=np.int64)
    xyz = np.column_stack([x, y, np.zeros(n)]).ravel().tolist()
    made = lmp.create_atoms(n, ids.tolist(), types.astype(int).tolist(), xyz)
    if made != n:
        raise RuntimeError(f"LAMMPS created {made} of {n} grains (outside the box?)")
    # set radius and mass of the new atoms, by id (serial: the local arrays are all atoms)
    idx = lmp.numpy.extract_atom("id")[: lmp.extract_global("nlocal")]
    rad = lmp.numpy.extract_atom("radius")
    rmass = lmp.numpy.extract_atom("rmass")
    sel = np.flatnonzero((idx >= first_id) & (idx < first_id + n))
    k = idx[sel] - first_id
    rad[sel] = 0.5 * diameter[k]
    rmass[sel] = diameter[k] ** 2


# --------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------


def container(s: DrawSettings, top: float) -> list[tuple[str, tuple[float, float, float, float]]]:
    """The container's wall segments up to height ``top``, in order round the material
    (material on each segment's left): side wall down, floor left to right (the drawpoint
    "gate" in the middle), footwall up. The container is convex."""
    cot = 1.0 / math.tan(math.radians(s.dip_deg)) if s.dip_deg < 90 else 0.0
    half = 0.5 * s.drawpoint_width
    xf = half + s.footwall_offset
    if s.ore_width is None:
        xl_bottom = xl_top = -s.left_extent
        side = "side wall"
    else:
        xl_bottom = xf - s.ore_width
        xl_top = xl_bottom + top * cot
        side = "hanging wall"
    if xl_bottom > -half + 1e-9:
        raise ValueError("the hanging wall (or side wall) must not lie over the drawpoint")
    segs = [(side, (xl_top, top, xl_bottom, 0.0)),
            ("floor left", (xl_bottom, 0.0, -half, 0.0)),
            ("drawpoint", (-half, 0.0, half, 0.0)),
            ("floor right", (half, 0.0, xf, 0.0)),
            ("footwall", (xf, 0.0, xf + top * cot, top))]
    return [(name, seg) for name, seg in segs if math.hypot(seg[2] - seg[0], seg[3] - seg[1]) > 1e-9]


def _left_normal(seg) -> tuple[float, float, float]:
    x0, y0, x1, y1 = seg
    length = math.hypot(x1 - x0, y1 - y0)
    return -(y1 - y0) / length, (x1 - x0) / length, length


def inside_distance(x: np.ndarray, y: np.ndarray, segs) -> np.ndarray:
    """Signed distance into the (convex) container: the smallest over the segments' lines."""
    d = np.full(x.shape, np.inf)
    for _, seg in segs:
        nx, ny, _ = _left_normal(seg)
        d = np.minimum(d, (x - seg[0]) * nx + (y - seg[1]) * ny)
    return d


def wall_grain_line(seg, extend_start: float, extend_end: float):
    """Centres of touching unit discs whose surface is the segment's line (they lie outside
    it, on the right), spread evenly from ``extend_start`` before its start to
    ``extend_end`` past its end (spacing at most 1: no grain passes between them)."""
    x0, y0, x1, y1 = seg
    nx, ny, length = _left_normal(seg)
    tx, ty = (x1 - x0) / length, (y1 - y0) / length
    a, b = -extend_start + 0.5, length + extend_end - 0.5
    n = max(1, int(math.ceil(b - a)) + 1)
    s = np.linspace(a, b, n) if b > a else np.array([0.5 * (a + b)])
    return x0 + s * tx - 0.5 * nx, y0 + s * ty - 0.5 * ny


def _wall_grains(segs) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Frozen wall grains (x, y, diameter, is_gate) along every segment of ``container``.

    Rows overshoot their ends by one grain where they meet another wall (corners closed)
    and stop flush at the drawpoint's edges, so that the opening is W_dp wide between the
    edge grains (centred at x = -W_dp/2 - 1/2 and W_dp/2 + 1/2, y = -1/2)."""
    ext = {"side wall": (1.0, 1.0), "hanging wall": (1.0, 1.0), "floor left": (1.0, 0.0),
           "drawpoint": (0.0, 0.0), "floor right": (0.0, 1.0), "footwall": (0.0, 1.0)}
    xs, ys, gate = [], [], []
    names = [name for name, _ in segs]
    for name, seg in segs:
        x, y = wall_grain_line(seg, *ext[name])
        xs.append(x)
        ys.append(y)
        gate.append(np.full(x.size, name == "drawpoint"))
    if "floor right" not in names:  # the footwall rises from the drawpoint's edge: its edge grain
        half = dict(segs)["drawpoint"][2]
        xs.append(np.array([half + 0.5]))
        ys.append(np.array([-0.5]))
        gate.append(np.array([False]))
    x, y, g = np.concatenate(xs), np.concatenate(ys), np.concatenate(gate)
    return x, y, np.ones(x.size), g


def hex_fill(segs, y_top: float, material: Material, rng: np.random.Generator, y_bottom: float = 0.0):
    """Grain centres on a jittered hexagonal lattice inside the container from y_bottom to y_top, and
    diameters uniform in [d_min, d_max]; no grain touches another or a wall."""
    a = material.d_max + 0.03
    h = a * math.sqrt(3) / 2
    xs_all = [seg[0] for _, seg in segs] + [seg[2] for _, seg in segs]
    x_lo, x_hi = min(xs_all) - a, max(xs_all) + a
    rows = np.arange(y_bottom + 0.5 * material.d_max + 0.05, y_top, h)
    pts = []
    for j, yr in enumerate(rows):
        xr = np.arange(x_lo + (0.5 * a if j % 2 else 0.0), x_hi, a)
        pts.append(np.column_stack([xr, np.full(xr.size, yr)]))
    p = np.concatenate(pts)
    p = p[inside_distance(p[:, 0], p[:, 1], segs) >= 0.5 * material.d_max + 0.05]
    p = p + rng.uniform(-0.01, 0.01, p.shape)
    d = rng.uniform(material.d_min, material.d_max, len(p))
    return p[:, 0], p[:, 1], d


def _setup_walls(lmp, segs, walls: str, material: Material, top: float) -> list[str]:
    """Region walls: one fix wall/gran/region per wall segment, on a block or prism region
    for the solid behind it (side out). Returns the ids of the drawpoint's (gate) fixes.
    Nothing to do for frozen-grain walls (they are atoms)."""
    if walls == "grains":
        return []
    if walls != "region":
        raise ValueError(f"walls must be 'grains' or 'region', not {walls!r}")
    gate_fixes = []
    for k, (name, (x0, y0, x1, y1)) in enumerate(segs):
        t = 3.0  # thickness of the solid behind the wall
        if abs(y1 - y0) < 1e-12:  # horizontal floor piece: solid below
            lo, hi = min(x0, x1), max(x0, x1)
            region = f"region w{k} block {lo!r} {hi!r} {-t!r} 0.0 -0.5 0.5 side out"
        elif abs(x1 - x0) < 1e-12:  # vertical side wall on the left: solid left of it
            region = f"region w{k} block {x0 - t!r} {x0!r} {-t!r} {top + 10.0!r} -0.5 0.5 side out"
        else:  # an inclined wall: a prism whose left (footwall) or right (hanging wall) face is the wall
            xb, yb, xt, yt = (x0, y0, x1, y1) if y1 > y0 else (x1, y1, x0, y0)
            xy = xt - xb
            if name == "footwall":
                region = f"region w{k} prism {xb!r} {xb + t!r} {yb!r} {yt!r} -0.5 0.5 {xy!r} 0.0 0.0 side out"
            else:
                region = f"region w{k} prism {xb - t!r} {xb!r} {yb!r} {yt!r} -0.5 0.5 {xy!r} 0.0 0.0 side out"
        lmp.command(region)
        lmp.command(f"fix wall{k} mobile wall/gran/region granular {material.pair_model()} region w{k}")
        if name == "drawpoint":
            gate_fixes.append(f"wall{k}")
    return gate_fixes


# --------------------------------------------------------------------------------------
# Measurements on the grains
# --------------------------------------------------------------------------------------


def overlaps(x: np.ndarray, y: np.ndarray, radius: np.ndarray, frozen: np.ndarray | None = None,
             segs=None) -> np.ndarray:
    """Overlaps r_i + r_j - |x_i - x_j| > 0 of all touching pairs (not frozen-frozen) and,
    when ``segs`` is given, of each grain with each wall line, in d. Cell lists in numpy."""
    n = x.size
    frozen = np.zeros(n, bool) if frozen is None else frozen
    found = [np.zeros(0)]
    if n > 1:
        c = 2.0 * float(radius.max())
        cx = np.floor((x - x.min()) / c).astype(np.int64)
        cy = np.floor((y - y.min()) / c).astype(np.int64)
        ny = int(cy.max()) + 3
        key = (cx + 1) * ny + (cy + 1)
        order = np.argsort(key, kind="stable")
        sk = key[order]
        occupancy = int(np.max(np.unique(sk, return_counts=True)[1]))
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                target = key + dx * ny + dy
                start = np.searchsorted(sk, target, "left")
                end = np.searchsorted(sk, target, "right")
                for k in range(occupancy):
                    i = np.flatnonzero(start + k < end)
                    j = order[start[i] + k]
                    keep = (j > i) & ~(frozen[i] & frozen[j])
                    i, j = i[keep], j[keep]
                    ov = radius[i] + radius[j] - np.hypot(x[i] - x[j], y[i] - y[j])
                    found.append(ov[ov > 0])
    if segs is not None:
        m = ~frozen
        for _, (x0, y0, x1, y1) in segs:
            tx, ty = x1 - x0, y1 - y0
            t = np.clip(((x[m] - x0) * tx + (y[m] - y0) * ty) / (tx * tx + ty * ty), 0.0, 1.0)
            ov = radius[m] - np.hypot(x[m] - (x0 + t * tx), y[m] - (y0 + t * ty))
            found.append(ov[ov > 0])
    return np.concatenate(found)


def max_overlap(*args, **kw) -> float:
    """The largest overlap (see ``overlaps``), in d."""
    ov = overlaps(*args, **kw)
    return float(ov.max()) if ov.size else 0.0


def packing_fraction(x, y, radius, segs, height: float, margin: float = 3.0) -> float:
    """Solid area fraction of the bed's interior: the part of the container at least ``margin``
    from every wall and from the levelled surface, counting the grains whose centres lie in it
    (edge effects cancel on average); its area from a 0.25 d grid of points."""
    xs = [v for _, seg in segs for v in (seg[0], seg[2])]
    gx, gy = np.meshgrid(np.arange(min(xs), max(xs), 0.25) + 0.125, np.arange(0.0, height, 0.25) + 0.125)
    inside = (inside_distance(gx, gy, segs) >= margin) & (gy <= height - margin)
    area = inside.sum() * 0.0625
    sel = (inside_distance(x, y, segs) >= margin) & (y <= height - margin)
    return float(np.sum(np.pi * radius[sel] ** 2) / area) if area > 0 else float("nan")


# --------------------------------------------------------------------------------------
# The draw test
# --------------------------------------------------------------------------------------


def run_steps(lmp, steps: int, pre: bool) -> float:
    t0 = time.perf_counter()
    lmp.command(f"run {int(steps)} pre {'yes' if pre else 'no'} post no")
    return time.perf_counter() - t0


def settle(lmp, mobile_type: int, ke_tol: float, check_steps: int, max_steps: int,
            phase: str, progress: Progress | None) -> tuple[float, int, bool]:
    """Run until the kinetic energy per mobile grain is below ke_tol, at most max_steps.
    Returns (seconds in LAMMPS, steps run, whether it settled)."""
    seconds, done, pre = 0.0, 0, True
    while done < max_steps:
        seconds += run_steps(lmp, check_steps, pre)
        pre = False
        done += check_steps
        st = grain_state(lmp)
        ke = _kinetic_energy_per_grain(st, st["type"] == mobile_type)
        if progress:
            progress(phase, done, max_steps)
        if ke < ke_tol:
            return seconds, done, True
    return seconds, done, False


def simulate_draw(s: DrawSettings, progress: Progress | None = None) -> DrawResult:
    """Fill, settle, level, settle, open the drawpoint and draw by gravity; see the module doc."""
    t_start = time.perf_counter()
    mat = s.material
    dt = mat.timestep()
    rng = np.random.default_rng(s.seed)

    # the loose lattice is ~0.63 solid; a settled bed ~0.82: fill higher by that ratio and a margin
    y_fill = s.fill_height * 1.45 + 3.0
    segs_fill = container(s, y_fill + 2.0)
    gx, gy, gd = hex_fill(segs_fill, y_fill, mat, rng)
    n_fill = gx.size

    top_box = y_fill + 30.0
    segs_box = container(s, top_box - 5.0)
    xs_all = [v for _, seg in segs_box for v in (seg[0], seg[2])]
    xlo, xhi = min(xs_all) - 5.0, max(xs_all) + 5.0
    ylo = -(s.exit_depth + 40.0)  # grains are deleted long before they reach the box's bottom

    lmp = open_lammps()
    try:
        version = lmp.version()
        init_box(lmp, xlo, xhi, ylo, top_box, mat)
        add_atoms(lmp, gx, gy, gd, np.ones(n_fill, int), first_id=1)
        wall_grains = np.zeros((0, 3))
        if s.walls == "grains":
            wx, wy, wd, wgate = _wall_grains(segs_box)
            add_atoms(lmp, wx, wy, wd, np.where(wgate, 3, 2), first_id=n_fill + 1)
            wall_grains = np.column_stack([wx, wy, wd])
        lmp.commands_list([
            "group mobile type 1", "group frozen type 2 3", "group gate type 3",
            "neigh_modify exclude group frozen frozen",
            "fix integ mobile nve/sphere disc",
            "fix grav mobile gravity 1.0 vector 0.0 -1.0 0.0",
        ])
        if s.walls == "grains":
            lmp.command("fix frz frozen freeze")  # pair granular then takes the mobile grain's mass as m_eff
        gate_fixes = _setup_walls(lmp, segs_box, s.walls, mat, top_box - 5.0)
        lmp.command("fix e2d all enforce2d")

        # 1. settle the poured lattice
        check = max(1, int(round(s.settle_check / dt)))
        max_settle = int(round(s.settle_max_time / dt))
        t_settle, n_settle, ok1 = settle(lmp, 1, s.settle_ke, check, max_settle, "settle", progress)

        # 2. level: delete the grains whose centres are above the fill height, settle again
        lmp.commands_list([f"region above block INF INF {s.fill_height!r} INF INF INF",
                           "group above region above", "group level intersect above mobile",
                           "delete_atoms group level compress no"])
        t2, n2, ok2 = settle(lmp, 1, s.settle_ke, check, max_settle, "level", progress)
        t_settle, n_settle = t_settle + t2, n_settle + n2

        st = grain_state(lmp)
        mob = st["type"] == 1
        order = np.argsort(st["id"][mob])
        ids = st["id"][mob][order]
        x0, y0 = st["x"][mob][order, 0], st["x"][mob][order, 1]
        diam = 2.0 * st["radius"][mob][order]
        frozen = st["type"] != 1
        ov = overlaps(st["x"][:, 0], st["x"][:, 1], st["radius"], frozen,
                      segs_box if s.walls == "region" else None)
        ov_settled, ov_mean = float(ov.max()), float(ov.mean())
        phi = packing_fraction(x0, y0, 0.5 * diam, segs_box, s.fill_height)

        # 3. open the drawpoint and draw
        if s.walls == "grains":
            lmp.command("delete_atoms group gate compress no")
        for fid in gate_fixes:
            lmp.command(f"unfix {fid}")
        open_segs = [(name, seg) for name, seg in segs_box if name != "drawpoint"]
        n_grains = ids.size
        target = s.target_count(n_grains)
        chunk = max(1, int(round(s.check_interval / dt)))
        step_open = int(lmp.get_thermo("step"))
        exit_id, exit_step = [], []
        t_draw, n_draw, pre, last_exit, reason, checks = 0.0, 0, True, 0, "time limit", 0
        ov_draw = 0.0
        max_draw_steps = int(round(s.max_draw_time / dt))
        while n_draw < max_draw_steps:
            t_draw += run_steps(lmp, chunk, pre)
            n_draw += chunk
            checks += 1
            x = local_array(lmp, "x")
            idl = local_array(lmp, "id").astype(np.int64)
            typ = local_array(lmp, "type")
            out = np.flatnonzero((typ == 1) & (x[:, 1] < -s.exit_depth))
            pre = False
            if out.size:
                # within one check the deepest grain left first; ties broken by id
                o = out[np.lexsort((idl[out], x[out, 1]))]
                exit_id.extend(idl[o].tolist())
                exit_step.extend([step_open + n_draw] * o.size)
                lmp.command("group gone id " + " ".join(map(str, idl[o].tolist())))
                lmp.commands_list(["delete_atoms group gone compress no", "group gone clear"])
                pre = True  # atoms changed: the next run must set up again
                last_exit = n_draw
            if s.overlap_every and checks % s.overlap_every == 0:
                st = grain_state(lmp)
                ov_draw = max(ov_draw, max_overlap(st["x"][:, 0], st["x"][:, 1], st["radius"], st["type"] != 1,
                                                   open_segs if s.walls == "region" else None))
            if progress:
                progress("draw", min(len(exit_id), target), target)
            if len(exit_id) >= target:
                reason = "target"
                break
            if (n_draw - last_exit) * dt > s.hangup_time:
                reason = "hang-up"
                break
    finally:
        lmp.close()

    settings = asdict(s)
    settings["dt"] = dt
    total = time.perf_counter() - t_start
    exit_step_a = np.array(exit_step, np.int64)
    return DrawResult(
        settings=settings, lammps_version=int(version), ids=ids, diameter=diam, x0=x0, y0=y0,
        exit_id=np.array(exit_id, np.int64), exit_step=exit_step_a,
        exit_time=(exit_step_a - step_open) * dt,
        wall_segments=np.array([seg for _, seg in segs_box], float), wall_names=[n for n, _ in segs_box],
        wall_grains=wall_grains, dt=dt, contact_time=mat.contact_time(),
        max_overlap_settled=ov_settled, mean_overlap_settled=ov_mean, max_overlap_draw=ov_draw, packing_fraction=phi,
        stop_reason=reason, settled=ok1 and ok2,
        timings={"settle": t_settle, "draw": t_draw, "python": total - t_settle - t_draw, "total": total},
        steps={"settle": n_settle, "draw": n_draw},
    )


#: Solid area fraction of a settled, levelled bed of these discs (measured: 0.82-0.83).
SETTLED_PACKING = 0.82
#: The normal stiffness kn grows with the bed's depth beyond this fill height (kn = 5000 up to
#: 60 d deep, in proportion beyond), so that the largest overlaps stay ~5 % d (measured with
#: kn = 5000: 4-5.5 % at 56 d, 6-8 % at 90 d).
KN_REFERENCE = (5000.0, 60.0)


def mean_grain_area(material: Material) -> float:
    """Mean area of a disc whose diameter is uniform in [d_min, d_max], d**2."""
    lo, hi = material.d_min, material.d_max
    if hi <= lo:
        return math.pi / 4 * lo**2
    return math.pi / 4 * (hi**3 - lo**3) / (3 * (hi - lo))


def stiffness_for_depth(height: float) -> float:
    """kn [m_d g / d] for a bed ``height`` d deep: 5000 up to 60 d, in proportion beyond (3 digits)."""
    kn, depth = KN_REFERENCE
    return float(f"{kn * max(1.0, height / depth):.3g}")


def draw_settings(*, n_grains: int | None = None, fill_height: float | None = None, dip_deg: float = 55.0,
                  drawpoint_width: float = 8.0, ore_width: float | None = None, aspect: float = 0.8,
                  material: Material | None = None, **kw) -> DrawSettings:
    """DrawSettings of a bed ``fill_height`` deep, or (without it) one that holds about
    ``n_grains`` grains once settled. Without a hanging wall (``ore_width`` None) the side wall
    stands ``aspect`` times the fill height left of the drawpoint's centre. The material's kn
    (when left at its default) grows with the depth (``stiffness_for_depth``). Lengths in d."""
    if (n_grains is None) == (fill_height is None):
        raise ValueError("give either n_grains or fill_height")
    mat = material or Material()
    cot = 1.0 / math.tan(math.radians(dip_deg)) if dip_deg < 90 else 0.0
    xf = 0.5 * drawpoint_width + kw.get("footwall_offset", 0.0)
    if fill_height is None:
        area = n_grains * mean_grain_area(mat) / SETTLED_PACKING
        if ore_width is not None:  # a parallelogram: the horizontal width times the height
            h = area / ore_width
        else:  # area(H) = (xf + aspect H) H + H^2 cot / 2
            a, b = aspect + 0.5 * cot, xf
            h = (-b + math.sqrt(b * b + 4 * a * area)) / (2 * a)
        fill_height = round(h, 2)
    if mat.kn == Material.kn:
        mat = replace(mat, kn=stiffness_for_depth(fill_height))
    left = kw.pop("left_extent", None)
    if left is None:
        left = round(aspect * fill_height, 2) if ore_width is None else DrawSettings.left_extent
    return DrawSettings(dip_deg=dip_deg, drawpoint_width=drawpoint_width, ore_width=ore_width,
                        fill_height=fill_height, left_extent=left, material=mat, **kw)


def heap_settings(material: Material, seed: int, orifice_height: float = 20.0) -> HeapSettings:
    """The heap test of ``material`` with its silo and floor scaled to the orifice's height
    (12 d: ~360 grains, ~5 s; 20 d: ~1,000 grains, ~30 s; the angle 1 deg lower at 12 d)."""
    k = orifice_height / 12.0
    return HeapSettings(seed=seed, material=material, orifice_height=orifice_height,
                        floor_half_width=40.0 * k, silo_width=16.0 * k, silo_fill=32.0 * k)


# --------------------------------------------------------------------------------------
# Heap test: the angle of repose of the same grains
# --------------------------------------------------------------------------------------


def heap_test(p: HeapSettings, progress: Progress | None = None) -> HeapResult:
    """Fixed-funnel heap: grains settle in a silo above a flat rough floor, the silo's orifice
    opens, and they run out onto the floor until the heap reaches the orifice; the angle is the
    slope of straight lines fitted to the heap's free surface on both flanks (between 15 % and
    85 % of its height)."""
    t0 = time.perf_counter()
    mat = p.material
    dt = mat.timestep()
    rng = np.random.default_rng(p.seed)
    h0, hw, ho = p.orifice_height, 0.5 * p.silo_width, 0.5 * p.orifice_width
    silo = [("silo left", (-hw, h0 + p.silo_fill * 1.5 + 5, -hw, h0)),
            ("silo floor left", (-hw, h0, -ho, h0)),
            ("orifice", (-ho, h0, ho, h0)),
            ("silo floor right", (ho, h0, hw, h0)),
            ("silo right", (hw, h0, hw, h0 + p.silo_fill * 1.5 + 5))]
    gx, gy, gd = hex_fill(silo, h0 + 1.45 * p.silo_fill, mat, rng)
    floor = [("heap floor", (-p.floor_half_width, 0.0, p.floor_half_width, 0.0))]
    walls = silo + floor
    wx, wy, wd, wgate = [], [], [], []
    for name, seg in walls:
        # the silo's walls sit outside the silo; the floor's grains below y = 0
        ext = 0.0 if name in ("orifice", "heap floor") or name.startswith("silo floor") else 1.0
        x, y = wall_grain_line(seg, ext, ext)
        wx.append(x)
        wy.append(y)
        wgate.append(np.full(x.size, name == "orifice"))
    wx, wy, wgate = np.concatenate(wx), np.concatenate(wy), np.concatenate(wgate)
    wd = np.ones(wx.size)
    top = h0 + 1.45 * p.silo_fill + 20
    lmp = open_lammps()
    try:
        version = lmp.version()
        init_box(lmp, -p.floor_half_width - 10, p.floor_half_width + 10, -40.0, top, mat)
        add_atoms(lmp, gx, gy, gd, np.ones(gx.size, int), 1)
        add_atoms(lmp, wx, wy, wd, np.where(wgate, 3, 2), gx.size + 1)
        lmp.commands_list([
            "group mobile type 1", "group frozen type 2 3", "group gate type 3",
            "neigh_modify exclude group frozen frozen",
            "fix integ mobile nve/sphere disc", "fix grav mobile gravity 1.0 vector 0.0 -1.0 0.0",
            "fix frz frozen freeze", "fix e2d all enforce2d"])
        check = max(1, int(round(p.check / dt)))
        max_steps = int(round(p.max_time / dt))
        settle(lmp, 1, p.settle_ke, check, max_steps, "heap settle", progress)  # grains at rest in the silo
        lmp.command("delete_atoms group gate compress no")
        done, pre = 0, True
        lmp.command("region below block INF INF INF -2.0 INF INF")
        while done < max_steps:
            run_steps(lmp, check, pre)
            done += check
            lmp.commands_list(["group gone region below", "delete_atoms group gone compress no",
                               "group gone clear"])  # grains that fell off the floor
            pre = True
            st = grain_state(lmp)
            mob = st["type"] == 1
            if progress:
                progress("heap", done, max_steps)
            if done * dt > 5.0 and _kinetic_energy_per_grain(st, mob) < p.settle_ke:
                break
        st = grain_state(lmp)
    finally:
        lmp.close()
    mob = (st["type"] == 1) & (st["x"][:, 1] < h0 - 0.5) & (st["x"][:, 1] > -1.0)
    x, y, r = st["x"][mob, 0], st["x"][mob, 1], st["radius"][mob]
    bins = np.arange(-p.floor_half_width, p.floor_half_width + 1e-9, 1.0)
    k = np.digitize(x, bins) - 1
    surf = np.full(bins.size - 1, np.nan)
    for i in np.unique(k[(k >= 0) & (k < surf.size)]):
        surf[i] = np.max(y[k == i] + r[k == i])
    xc = 0.5 * (bins[1:] + bins[:-1])
    height = float(np.nanmax(surf))
    angles = []
    for side in (xc < -ho, xc > ho):
        m = side & np.isfinite(surf) & (surf > 0.15 * height) & (surf < 0.85 * height)
        slope = np.polyfit(xc[m], surf[m], 1)[0] if m.sum() >= 3 else np.nan
        angles.append(math.degrees(math.atan(abs(slope))))
    return HeapResult(angle_deg=float(np.nanmean(angles)), left_deg=angles[0], right_deg=angles[1],
                      heap_height=height, profile_x=xc, profile_y=surf, n_grains=int(mob.sum()),
                      lammps_version=int(version), seconds=time.perf_counter() - t0)


def repose_angle(p: HeapSettings, progress: Progress | None = None) -> float:
    """The angle of repose [degrees] of the grains of ``p.material`` (see heap_test)."""
    return heap_test(p, progress).angle_deg
