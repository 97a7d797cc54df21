"""An ore geometry for a recovery and dilution forecast: parsed, validated, converted.

A geometry file (TOML, ``docs/forecast.md``) gives the ore's section as a closed polygon
of [x, z] vertices in the tests' frame (drawpoint at (0, 0), z up, x positive towards the
inclined wall's side) in a stated ``length_unit``; everything else above z = 0 is waste.
Pure: no database, no files except ``load_geometry``'s one read.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

LENGTH_UNITS_M = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0}
KEYS = ("name", "length_unit", "ore", "ore_grade", "waste_grade", "cutoff")
DEFAULT_CUTOFF = 0.5


class GeometryError(ValueError):
    """A refused geometry: ``key`` names the field, ``reason`` says what is wrong."""

    def __init__(self, key: str, reason: str):
        super().__init__(f"{key}: {reason}")
        self.key, self.reason = key, reason


@dataclass(frozen=True)
class OreGeometry:
    """A validated ore section. ``vertices`` (n, 2) [length_unit], counter-clockwise, not closed."""

    name: str
    length_unit: str
    vertices: np.ndarray
    ore_grade: float | None = None
    waste_grade: float | None = None
    cutoff: float = DEFAULT_CUTOFF
    sha256: str = ""  # of the file's bytes (or of a canonical text for built-in geometries)

    def in_unit(self, unit: str) -> np.ndarray:
        """The vertices in ``unit`` (mm, cm, dm or m)."""
        return self.vertices * (LENGTH_UNITS_M[self.length_unit] / LENGTH_UNITS_M[unit])

    @property
    def area(self) -> float:
        """Area of the ore section [length_unit**2] (shoelace)."""
        return polygon_area(self.vertices)


def polygon_area(v: np.ndarray) -> float:
    """Signed area of a polygon given without its closing vertex: > 0 counter-clockwise."""
    x, z = v[:, 0], v[:, 1]
    return 0.5 * float(np.dot(x, np.roll(z, -1)) - np.dot(np.roll(x, -1), z))


def _cross(o, a, b) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _on_segment(p, a, b) -> bool:
    return min(a[0], b[0]) <= p[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= p[1] <= max(a[1], b[1])


def segments_touch(a, b, c, d) -> bool:
    """Whether closed segments ab and cd share a point (exact orientation tests)."""
    d1, d2, d3, d4 = _cross(c, d, a), _cross(c, d, b), _cross(a, b, c), _cross(a, b, d)
    if ((d1 > 0) != (d2 > 0)) and d1 != 0 and d2 != 0 and ((d3 > 0) != (d4 > 0)) and d3 != 0 and d4 != 0:
        return True
    return ((d1 == 0 and _on_segment(a, c, d)) or (d2 == 0 and _on_segment(b, c, d))
            or (d3 == 0 and _on_segment(c, a, b)) or (d4 == 0 and _on_segment(d, a, b)))


def first_self_intersection(v: np.ndarray) -> tuple[int, int] | None:
    """Indices (i, j) of two edges that meet other than at their shared vertex, or None.

    Edge i runs from vertex i to vertex i+1 (the last back to the first). O(n**2): ore
    sections have tens of vertices.
    """
    n = len(v)
    for i in range(n):
        a, b = v[i], v[(i + 1) % n]
        for j in range(i + 1, n):
            c, d = v[j], v[(j + 1) % n]
            if j == i + 1 or (i == 0 and j == n - 1):  # neighbours share one vertex
                shared = b if j == i + 1 else a
                other = d if j == i + 1 else c
                # they may only meet there: overlap along a line is an intersection
                if _cross(a, b, other) == 0 and _on_segment(other, a, b) and not np.array_equal(other, shared):
                    return i, j
                far = a if j == i + 1 else b
                if _cross(c, d, far) == 0 and _on_segment(far, c, d) and not np.array_equal(far, shared):
                    return i, j
                continue
            if segments_touch(a, b, c, d):
                return i, j
    return None


def _number(data: dict, key: str, *, low: float | None = None, high: float | None = None,
            low_open: bool = False) -> float | None:
    if key not in data:
        return None
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise GeometryError(key, f"must be a finite number, got {value!r}")
    if low is not None and (value <= low if low_open else value < low):
        raise GeometryError(key, f"must be {'>' if low_open else '>='} {low:g}, got {value!r}")
    if high is not None and value > high:
        raise GeometryError(key, f"must be <= {high:g}, got {value!r}")
    return float(value)


def validate_polygon(ore, key: str = "ore") -> np.ndarray:
    """The polygon as an (n, 2) counter-clockwise array without its closing vertex.

    The list must be closed: its last vertex repeats the first. Refused, each by name:
    not a list of [x, z] pairs, open, fewer than 3 distinct vertices, a vertex below
    z = 0, repeated consecutive vertices, self-intersecting, zero area.
    """
    if not isinstance(ore, list) or not all(
            isinstance(p, list) and len(p) == 2 and all(isinstance(c, (int, float)) and not isinstance(c, bool)
                                                        for c in p) for p in ore):
        raise GeometryError(key, "must be a list of [x, z] number pairs")
    v = np.array(ore, dtype=float).reshape(-1, 2)
    if not np.isfinite(v).all():
        raise GeometryError(key, "vertices must be finite numbers")
    if len(v) < 2 or not np.array_equal(v[0], v[-1]):
        first = v[0].tolist() if len(v) else None
        raise GeometryError(key, f"polygon is open: the last vertex must repeat the first {first}")
    v = v[:-1]
    if len(v) < 3:
        raise GeometryError(key, f"polygon has {len(v)} distinct vertices; it needs at least 3")
    below = np.flatnonzero(v[:, 1] < 0.0)
    if below.size:
        raise GeometryError(f"{key}[{below[0]}]", f"vertex {v[below[0]].tolist()} lies below z = 0 (the drawpoint level)")
    repeated = np.flatnonzero((v == np.roll(v, -1, axis=0)).all(axis=1))
    if repeated.size:
        i = int(repeated[0])
        raise GeometryError(f"{key}[{i + 1}]", f"vertex {v[i].tolist()} repeats the one before it")
    hit = first_self_intersection(v)
    if hit is not None:
        i, j = hit
        raise GeometryError(key, f"polygon is self-intersecting: edge {i} ({v[i].tolist()} to "
                                 f"{v[(i + 1) % len(v)].tolist()}) meets edge {j} ({v[j].tolist()} to "
                                 f"{v[(j + 1) % len(v)].tolist()})")
    area = polygon_area(v)
    if area == 0.0:
        raise GeometryError(key, "polygon has zero area")
    return v if area > 0 else v[::-1].copy()


def parse_geometry(text: str, name: str, sha256: str | None = None) -> OreGeometry:
    """Parse and validate a geometry file's text; ``name`` unless the file names itself."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise GeometryError("toml", str(exc)) from None
    unknown = sorted(set(data) - set(KEYS))
    if unknown:
        raise GeometryError(unknown[0], f"unknown key; known keys: {', '.join(KEYS)}")
    for key in ("length_unit", "ore"):
        if key not in data:
            raise GeometryError(key, "missing (required)")
    unit = data["length_unit"]
    if unit not in LENGTH_UNITS_M:
        raise GeometryError("length_unit", f"unknown unit {unit!r}; use mm, cm, dm or m")
    if "name" in data and (not isinstance(data["name"], str) or not data["name"].strip()):
        raise GeometryError("name", "must be a non-empty string")
    vertices = validate_polygon(data["ore"])
    cutoff = _number(data, "cutoff", low=0.0, high=1.0, low_open=True)
    ore_grade = _number(data, "ore_grade", low=0.0)
    waste_grade = _number(data, "waste_grade", low=0.0)
    if (ore_grade is None) != (waste_grade is None):
        missing = "waste_grade" if waste_grade is None else "ore_grade"
        raise GeometryError(missing, "give both ore_grade and waste_grade, or neither")
    shown = str(data.get("name", name)).strip()
    if len(shown) > 100:  # the stored name's column
        raise GeometryError("name", f"at most 100 characters, got {len(shown)} (give a shorter name key)")
    return OreGeometry(
        name=shown, length_unit=unit, vertices=vertices,
        ore_grade=ore_grade, waste_grade=waste_grade,
        cutoff=DEFAULT_CUTOFF if cutoff is None else cutoff,
        sha256=sha256 or hashlib.sha256(text.encode()).hexdigest())


def load_geometry(path: Path | str) -> OreGeometry:
    """Read and validate a geometry file; named after the file's stem unless it says ``name``."""
    path = Path(path)
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise GeometryError("file", "is not UTF-8 text") from None
    return parse_geometry(text, path.stem, hashlib.sha256(raw).hexdigest())
