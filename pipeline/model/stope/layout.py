"""A stope layout: the ore body, its sublevels and drifts, parsed from TOML and validated.

The layout's frame is a vertical section across the strike, in the file's ``length_unit``
(the mine's, after ``scale``): z up, z = 0 the level of sublevel 1's drawpoint, x positive
towards the footwall's side, so both walls rise towards +x like the fitted law's upper flow
axis (``docs/stope.md``). With ``dip_deg`` and ``width`` the footwall passes through (0, 0)
and the hanging wall lies ``width`` to its left at every level. Drift k (k = 1 is the
highest) sits at level z_k = -(k - 1) H, ``offset_k`` horizontally from the footwall
towards the hanging wall. The ore lies between the walls from the lowest drift's level
up to ``top``; everything else is waste. Pure: no database, no files except
``load_layout``'s one read.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pipeline.model.forecast.geometry import DEFAULT_CUTOFF, LENGTH_UNITS_M

KEYS = ("name", "length_unit", "scale", "ore_body", "sublevels", "ore_grade", "waste_grade", "grid", "search")
ORE_BODY_KEYS = ("dip_deg", "width", "footwall", "hanging_wall", "top")
SUBLEVEL_KEYS = ("interval", "count", "offset", "cutoff")
GRID_KEYS = ("resolution", "increments")
SEARCH_KEYS = ("interval", "offset", "cutoff", "dilution_limit")
DEFAULT_RESOLUTION = 56  # cells across the ore body's horizontal width (at sublevel 1's level)
DEFAULT_INCREMENTS = 100  # draw increments per sublevel up to the IEZ reaching 1.5 x its slice's height
DEFAULT_DILUTION_LIMIT = 0.25
MAX_SUBLEVELS = 50
# a search grid left out of the file: factors of the layout's interval, fractions of the width, cut-offs
SEARCH_INTERVAL_FACTORS = (0.6, 0.8, 1.0, 1.2, 1.4)
SEARCH_OFFSET_FRACTIONS = (0.1, 0.3, 0.5, 0.7, 0.9)
SEARCH_CUTOFFS = (0.3, 0.4, 0.5, 0.6)


class LayoutError(ValueError):
    """A refused layout: ``key`` names the field (``ore_body.width``), ``reason`` says what is wrong."""

    def __init__(self, key: str, reason: str):
        super().__init__(f"{key}: {reason}")
        self.key, self.reason = key, reason


@dataclass(frozen=True)
class Wall:
    """A straight wall x = x0 + z cot [length unit]; cot >= 0 (rising towards +x, or vertical)."""

    x0: float
    cot: float

    def x(self, z):
        return self.x0 + np.asarray(z, float) * self.cot

    @property
    def dip_deg(self) -> float:
        return 90.0 if self.cot == 0 else math.degrees(math.atan2(1.0, self.cot))

    def scaled(self, k: float) -> "Wall":
        return Wall(self.x0 * k, self.cot)


@dataclass(frozen=True)
class SearchGrid:
    """The layouts ``--search`` tries (every combination) and the dilution limit of the best."""

    interval: tuple[float, ...]
    offset: tuple[float, ...]
    cutoff: tuple[float, ...]
    dilution_limit: float = DEFAULT_DILUTION_LIMIT

    @property
    def size(self) -> int:
        return len(self.interval) * len(self.offset) * len(self.cutoff)


@dataclass(frozen=True)
class StopeLayout:
    """A validated layout; lengths in ``length_unit`` (the mine's)."""

    name: str
    length_unit: str
    scale: float
    footwall: Wall
    hanging_wall: Wall
    top: float
    interval: float
    count: int
    offsets: tuple[float, ...]  # one per sublevel, from the footwall towards the hanging wall
    cutoff: float = DEFAULT_CUTOFF
    ore_grade: float | None = None
    waste_grade: float | None = None
    resolution: int = DEFAULT_RESOLUTION
    increments: int = DEFAULT_INCREMENTS
    search: SearchGrid | None = None
    sha256: str = ""

    @property
    def levels(self) -> np.ndarray:
        """z of each sublevel's drawpoint [length unit], highest first."""
        return -self.interval * np.arange(self.count)

    @property
    def drawpoints(self) -> np.ndarray:
        """(count, 2): each drawpoint's (x, z) [length unit]."""
        z = self.levels
        return np.column_stack([self.footwall.x(z) - np.asarray(self.offsets), z])

    @property
    def bottom(self) -> float:
        return float(self.levels[-1])

    @property
    def width(self) -> float:
        """Horizontal width between the walls at sublevel 1's level [length unit]."""
        return float(self.footwall.x(0.0) - self.hanging_wall.x(0.0))

    def slice_bounds(self) -> np.ndarray:
        """(count, 2): the z range [low, high) of each sublevel's slice; the first reaches ``top``."""
        z = self.levels
        return np.column_stack([z, np.concatenate([[self.top], z[:-1]])])

    def ore_polygon(self, low: float | None = None, high: float | None = None) -> np.ndarray:
        """The ore between levels ``low`` and ``high`` (default: the lowest drift, ``top``), CCW."""
        lo = self.bottom if low is None else low
        hi = self.top if high is None else high
        fw, hw = self.footwall, self.hanging_wall
        return np.array([[float(hw.x(lo)), lo], [float(fw.x(lo)), lo], [float(fw.x(hi)), hi], [float(hw.x(hi)), hi]])

    def is_ore(self, x, z) -> np.ndarray:
        """Whether (x, z) lies in the ore body (between the walls, from the lowest drift to ``top``)."""
        x, z = np.asarray(x, float), np.asarray(z, float)
        return (z >= self.bottom) & (z <= self.top) & (x >= self.hanging_wall.x(z)) & (x <= self.footwall.x(z))

    def with_design(self, interval: float | None = None, offset: float | None = None,
                    cutoff: float | None = None) -> "StopeLayout":
        """The same ore body with another interval, one offset for every drift, or cut-off."""
        return replace(self, interval=self.interval if interval is None else float(interval),
                       offsets=self.offsets if offset is None else (float(offset),) * self.count,
                       cutoff=self.cutoff if cutoff is None else float(cutoff))

    def design_label(self) -> str:
        offs = sorted(set(self.offsets))
        off = f"{offs[0]:g}" if len(offs) == 1 else "/".join(f"{o:g}" for o in self.offsets)
        return f"H={self.interval:g} offset={off} cutoff={self.cutoff:g}"


# --- parsing ----------------------------------------------------------------------

def _num(table: dict, key: str, where: str, *, low: float | None = None, high: float | None = None,
         low_open: bool = False, required: bool = False, integer: bool = False):
    if key not in table:
        if required:
            raise LayoutError(f"{where}{key}", "missing (required)")
        return None
    value = table[key]
    name = f"{where}{key}"
    if integer:
        if isinstance(value, bool) or not isinstance(value, int):
            raise LayoutError(name, f"must be a whole number, got {value!r}")
    elif isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise LayoutError(name, f"must be a finite number, got {value!r}")
    if low is not None and (value <= low if low_open else value < low):
        raise LayoutError(name, f"must be {'>' if low_open else '>='} {low:g}, got {value!r}")
    if high is not None and value > high:
        raise LayoutError(name, f"must be <= {high:g}, got {value!r}")
    return value if integer else float(value)


def _table(data: dict, key: str, known: tuple[str, ...], required: bool) -> dict:
    if key not in data:
        if required:
            raise LayoutError(key, "missing (required table)")
        return {}
    table = data[key]
    if not isinstance(table, dict):
        raise LayoutError(key, f"must be a table ([{key}]), got {table!r}")
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise LayoutError(f"{key}.{unknown[0]}", f"unknown key; known keys: {', '.join(known)}")
    return table


def _wall(table: dict, key: str) -> Wall:
    line = table[key]
    name = f"ore_body.{key}"
    if not (isinstance(line, list) and len(line) == 2 and all(
            isinstance(p, list) and len(p) == 2 and all(isinstance(c, (int, float)) and not isinstance(c, bool)
                                                        and math.isfinite(c) for c in p) for p in line)):
        raise LayoutError(name, f"must be two [x, z] points, got {line!r}")
    (x1, z1), (x2, z2) = (map(float, p) for p in line)
    if z1 == z2:
        raise LayoutError(name, f"the two points lie on one level (z = {z1:g}): a wall is not horizontal")
    cot = (x2 - x1) / (z2 - z1)
    if cot < 0:
        raise LayoutError(name, "must rise towards +x (x grows with z): mirror the section so the footwall "
                                "lies on the +x side")
    return Wall(x1 - z1 * cot, cot)


def _list(table: dict, key: str, where: str, *, low: float, low_open: bool, high: float | None = None) -> tuple[float, ...]:
    values = table[key]
    name = f"{where}{key}"
    if not isinstance(values, list) or not values:
        raise LayoutError(name, f"must be a non-empty list of numbers, got {values!r}")
    out = [_num({key: v}, key, where, low=low, low_open=low_open, high=high) for v in values]
    if len(set(out)) != len(out):
        raise LayoutError(name, "repeats a value")
    return tuple(sorted(out))


def parse_layout(text: str, name: str, sha256: str | None = None) -> StopeLayout:
    """Parse and validate a layout file's text; ``name`` unless the file names itself."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise LayoutError("toml", str(exc)) from None
    unknown = sorted(set(data) - set(KEYS))
    if unknown:
        raise LayoutError(unknown[0], f"unknown key; known keys: {', '.join(KEYS)}")
    if "length_unit" not in data:
        raise LayoutError("length_unit", "missing (required)")
    unit = data["length_unit"]
    if unit not in LENGTH_UNITS_M:
        raise LayoutError("length_unit", f"unknown unit {unit!r}; use mm, cm, dm or m")
    if "name" in data and (not isinstance(data["name"], str) or not data["name"].strip()):
        raise LayoutError("name", "must be a non-empty string")
    shown = str(data.get("name", name)).strip()
    if len(shown) > 100:
        raise LayoutError("name", f"at most 100 characters, got {len(shown)} (give a shorter name key)")
    scale = _num(data, "scale", "", low=0.0, low_open=True)
    body = _table(data, "ore_body", ORE_BODY_KEYS, True)
    top = _num(body, "top", "ore_body.", low=0.0, low_open=True, required=True)
    by_dip = [k for k in ("dip_deg", "width") if k in body]
    by_lines = [k for k in ("footwall", "hanging_wall") if k in body]
    if by_dip and by_lines:
        raise LayoutError(f"ore_body.{by_lines[0]}", "give dip_deg and width, or footwall and hanging_wall, not both")
    if by_lines:
        for k in ("footwall", "hanging_wall"):
            if k not in body:
                raise LayoutError(f"ore_body.{k}", "missing: give both wall lines")
        footwall, hanging = _wall(body, "footwall"), _wall(body, "hanging_wall")
    else:
        dip = _num(body, "dip_deg", "ore_body.", low=0.0, low_open=True, high=90.0, required=True)
        width = _num(body, "width", "ore_body.", low=0.0, low_open=True, required=True)
        cot = 0.0 if dip == 90.0 else 1.0 / math.tan(math.radians(dip))
        footwall, hanging = Wall(0.0, cot), Wall(-width, cot)
    subs = _table(data, "sublevels", SUBLEVEL_KEYS, True)
    interval = _num(subs, "interval", "sublevels.", low=0.0, low_open=True, required=True)
    count = _num(subs, "count", "sublevels.", low=1, high=MAX_SUBLEVELS, required=True, integer=True)
    if "offset" not in subs:
        raise LayoutError("sublevels.offset", "missing (required): each drift's horizontal distance from the footwall")
    raw = subs["offset"]
    if isinstance(raw, list):
        if len(raw) != count:
            raise LayoutError("sublevels.offset", f"lists {len(raw)} offsets for {count} sublevels")
        offsets = tuple(_num({"offset": v}, "offset", "sublevels.", low=0.0) for v in raw)
    else:
        offsets = (_num(subs, "offset", "sublevels.", low=0.0),) * count
    cutoff = _num(subs, "cutoff", "sublevels.", low=0.0, low_open=True, high=1.0)
    ore_grade = _num(data, "ore_grade", "", low=0.0)
    waste_grade = _num(data, "waste_grade", "", low=0.0)
    if (ore_grade is None) != (waste_grade is None):
        missing = "waste_grade" if waste_grade is None else "ore_grade"
        raise LayoutError(missing, "give both ore_grade and waste_grade, or neither")
    grid = _table(data, "grid", GRID_KEYS, False)
    resolution = _num(grid, "resolution", "grid.", low=4, high=400, integer=True)
    increments = _num(grid, "increments", "grid.", low=20, high=5000, integer=True)
    layout = StopeLayout(
        name=shown, length_unit=unit, scale=1.0 if scale is None else scale, footwall=footwall,
        hanging_wall=hanging, top=top, interval=interval, count=count, offsets=offsets,
        cutoff=DEFAULT_CUTOFF if cutoff is None else cutoff, ore_grade=ore_grade, waste_grade=waste_grade,
        resolution=DEFAULT_RESOLUTION if resolution is None else resolution,
        increments=DEFAULT_INCREMENTS if increments is None else increments,
        sha256=sha256 or hashlib.sha256(text.encode()).hexdigest())
    _check_geometry(layout)
    search = _table(data, "search", SEARCH_KEYS, False)
    return replace(layout, search=_search_grid(search, layout))


def _check_geometry(layout: StopeLayout) -> None:
    fw, hw = layout.footwall, layout.hanging_wall
    for z in (layout.bottom, layout.top):
        if not float(hw.x(z)) < float(fw.x(z)):
            raise LayoutError("ore_body.hanging_wall", f"must lie left of (at smaller x than) the footwall at every "
                                                       f"mined level; at z = {z:g} it does not")
    for k, (x, z) in enumerate(layout.drawpoints, start=1):
        if not float(hw.x(z)) <= x <= float(fw.x(z)):
            raise LayoutError("sublevels.offset", f"drift {k} (x = {x:.4g} at z = {z:.4g}) lies outside the ore body: "
                                                  f"the offset must lie within the body's width there")


def default_search(layout: StopeLayout) -> SearchGrid:
    """The grid ``--search`` tries when the file has no [search] keys: 5 intervals x 5 offsets x 4 cut-offs."""
    width = min(float(layout.footwall.x(z) - layout.hanging_wall.x(z)) for z in (layout.bottom, 0.0))
    return SearchGrid(tuple(layout.interval * f for f in SEARCH_INTERVAL_FACTORS),
                      tuple(width * f for f in SEARCH_OFFSET_FRACTIONS), SEARCH_CUTOFFS)


def _search_grid(table: dict, layout: StopeLayout) -> SearchGrid:
    base = default_search(layout)
    grid = SearchGrid(
        _list(table, "interval", "search.", low=0.0, low_open=True) if "interval" in table else base.interval,
        _list(table, "offset", "search.", low=0.0, low_open=False) if "offset" in table else base.offset,
        _list(table, "cutoff", "search.", low=0.0, low_open=True, high=1.0) if "cutoff" in table else base.cutoff,
        _num(table, "dilution_limit", "search.", low=0.0, low_open=True, high=1.0) or DEFAULT_DILUTION_LIMIT)
    for h in grid.interval:
        for off in grid.offset:
            try:
                _check_geometry(layout.with_design(interval=h, offset=off))
            except LayoutError as exc:
                raise LayoutError("search.offset" if "offset" in exc.key else "search.interval",
                                  f"the layout with H = {h:g}, offset {off:g}: {exc.reason}") from None
    if grid.size > 10_000:
        raise LayoutError("search", f"{grid.size} layouts; at most 10000")
    return grid


def load_layout(path: Path | str) -> StopeLayout:
    """Read and validate a layout file; named after the file's stem unless it says ``name``."""
    path = Path(path)
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise LayoutError("file", "is not UTF-8 text") from None
    return parse_layout(text, path.stem, hashlib.sha256(raw).hexdigest())
