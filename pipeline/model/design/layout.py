"""Layout files (TOML): a planned test's markers, draw steps and repetitions.

Keys (docs/design.md): ``length_unit`` (mm, cm, dm, m; default mm) and ``mass_unit`` (g,
kg; default kg); the levels as ``levels = [...]`` or ``first_level``, ``last_level`` and
``level_spacing``; the markers of each level as ``markers_per_level`` and
``marker_spacing``, centred on the flow axis of the level (``centre = "flow_axis"``, the
default) or on x = 0 (``centre = "zero"``), or instead every marker as ``markers = [[x,
z], ...]``; ``step_mass``, ``total_mass`` and ``repetitions`` (each left out: as tested);
``bulk_density_kg_m3`` and ``model_thickness`` [length_unit] (left out: as tested); and an
optional ``[parameters]`` table (alpha, beta, alpha1, beta1, f, sigma, z_l, and optionally
p_misread, p_lost, dip_deg, ``unit`` default dm) to use instead of the scheme's fit.

``parse_layout`` is pure (text in, ``Layout`` out) and refuses a bad layout with a
``LayoutError`` that names the key and the reason.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace

import numpy as np

LENGTH_UNITS_M = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0}
MASS_UNITS_KG = {"g": 1e-3, "kg": 1.0}
CENTRES = ("flow_axis", "zero")
PARAMETER_KEYS = ("alpha", "beta", "alpha1", "beta1", "f", "sigma", "z_l")
OPTIONAL_PARAMETER_KEYS = ("p_misread", "p_lost", "dip_deg", "unit")
KEYS = ("length_unit", "mass_unit", "levels", "first_level", "last_level", "level_spacing", "markers_per_level",
        "marker_spacing", "centre", "markers", "step_mass", "total_mass", "repetitions", "bulk_density_kg_m3",
        "model_thickness", "parameters", "name")
MAX_MARKERS = 200_000
MAX_STEPS = 100_000


class LayoutError(ValueError):
    """A layout the file cannot mean: ``key`` and ``reason``; str() is "key: reason"."""

    def __init__(self, key: str, reason: str):
        self.key, self.reason = key, reason
        super().__init__(f"{key}: {reason}")


@dataclass(frozen=True)
class Layout:
    """A planned test, in SI (lengths m, masses kg). None: take it from the tests as tested.

    Markers are either ``markers_m`` (explicit (x, z) pairs) or per level: ``levels_m``
    with ``markers_per_level`` markers ``marker_spacing_m`` apart, centred per ``centre``.
    """

    name: str
    levels_m: tuple[float, ...] = ()
    markers_per_level: int = 0
    marker_spacing_m: float = 0.0
    centre: str = "flow_axis"
    markers_m: tuple[tuple[float, float], ...] = ()
    step_mass_kg: float | None = None
    total_mass_kg: float | None = None
    repetitions: int | None = None
    bulk_density_kg_m3: float | None = None
    model_thickness_m: float | None = None
    parameters: dict = field(default_factory=dict)  # as in the file's [parameters], z_l in its unit

    def positions_m(self, z_l_m: float, cot_dip: float) -> tuple[np.ndarray, np.ndarray]:
        """The markers' (x, z) [m]; flow-axis rows are centred on x = (z - z_L) cot(dip) above z_L."""
        if self.markers_m:
            xz = np.array(self.markers_m, float)
            return xz[:, 0], xz[:, 1]
        z = np.array(self.levels_m, float)
        k = np.arange(self.markers_per_level) - 0.5 * (self.markers_per_level - 1)
        centre = np.zeros_like(z)
        if self.centre == "flow_axis":
            centre = np.where(z > z_l_m, (z - z_l_m) * cot_dip, 0.0)
        x = centre[:, None] + self.marker_spacing_m * k[None, :]
        return x.ravel(), np.repeat(z, k.size)

    def with_defaults(self, **as_tested) -> "Layout":
        """Fill what the file left out (None) from ``as_tested`` (same field names)."""
        return replace(self, **{k: v for k, v in as_tested.items() if getattr(self, k) is None})

    def cumulative_mass_kg(self) -> np.ndarray:
        """Cumulative mass after each step: equal steps until the total is drawn (the last may be short)."""
        n = math.ceil(self.total_mass_kg / self.step_mass_kg - 1e-9)
        return np.minimum(self.step_mass_kg * np.arange(1, n + 1), self.total_mass_kg)


def _number(table: dict, key: str, *, positive=True, integer=False, where=""):
    value = table[key]
    name = f"{where}{key}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise LayoutError(name, f"must be a number, got {value!r}")
    if integer and not (isinstance(value, int) or float(value).is_integer()):
        raise LayoutError(name, f"must be a whole number, got {value!r}")
    if not math.isfinite(value):
        raise LayoutError(name, f"must be finite, got {value!r}")
    if positive and value <= 0:
        raise LayoutError(name, f"must be > 0, got {value!r}")
    return int(value) if integer else float(value)


def _unit(table: dict, key: str, units: dict, default: str, where="") -> str:
    value = table.get(key, default)
    if value not in units:
        raise LayoutError(f"{where}{key}", f"unknown unit {value!r}; known: {', '.join(units)}")
    return value


def _levels(table: dict, metre: float) -> tuple[float, ...]:
    if "levels" in table:
        if any(k in table for k in ("first_level", "last_level", "level_spacing")):
            raise LayoutError("levels", "give either levels or first_level/last_level/level_spacing, not both")
        raw = table["levels"]
        if not isinstance(raw, list) or not raw:
            raise LayoutError("levels", "must be a non-empty list of heights")
        levels = [_number({"levels": v}, "levels") for v in raw]
        if len(set(levels)) != len(levels):
            raise LayoutError("levels", "holds the same level twice")
        return tuple(v * metre for v in sorted(levels))
    missing = [k for k in ("first_level", "last_level", "level_spacing") if k not in table]
    if len(missing) == 3:
        raise LayoutError("levels", "missing: give levels, or first_level, last_level and level_spacing")
    if missing:
        raise LayoutError(missing[0], "missing (first_level, last_level and level_spacing go together)")
    first, last, spacing = (_number(table, k) for k in ("first_level", "last_level", "level_spacing"))
    if last < first:
        raise LayoutError("last_level", f"must be >= first_level ({first:g}), got {last:g}")
    n = int(math.floor((last - first) / spacing + 1e-9)) + 1
    if n > MAX_MARKERS:
        raise LayoutError("level_spacing", f"gives {n} levels; at most {MAX_MARKERS}")
    return tuple((first + spacing * i) * metre for i in range(n))


def _markers(table: dict, metre: float) -> tuple[tuple[float, float], ...]:
    raw = table["markers"]
    if not isinstance(raw, list) or not raw:
        raise LayoutError("markers", "must be a non-empty list of [x, z] pairs")
    if len(raw) > MAX_MARKERS:
        raise LayoutError("markers", f"holds {len(raw)} markers; at most {MAX_MARKERS}")
    out = []
    for i, pair in enumerate(raw):
        where = f"markers[{i}]"
        if not isinstance(pair, list) or len(pair) != 2:
            raise LayoutError(where, f"must be a pair [x, z], got {pair!r}")
        x = _number({"x": pair[0]}, "x", positive=False, where=where + ".")
        z = _number({"z": pair[1]}, "z", where=where + ".")
        out.append((x * metre, z * metre))
    if len(set(out)) != len(out):
        raise LayoutError("markers", "holds the same position twice")
    return tuple(out)


def _parameters(raw) -> dict:
    if not isinstance(raw, dict):
        raise LayoutError("parameters", "must be a table [parameters]")
    unknown = sorted(set(raw) - set(PARAMETER_KEYS) - set(OPTIONAL_PARAMETER_KEYS))
    if unknown:
        raise LayoutError(f"parameters.{unknown[0]}", "unknown key; known: "
                          + ", ".join((*PARAMETER_KEYS, *OPTIONAL_PARAMETER_KEYS)))
    missing = [k for k in PARAMETER_KEYS if k not in raw]
    if missing:
        raise LayoutError(f"parameters.{missing[0]}", "missing (a [parameters] table gives all of "
                          + ", ".join(PARAMETER_KEYS) + ")")
    out = {k: _number(raw, k, where="parameters.") for k in PARAMETER_KEYS}
    for k in ("p_misread", "p_lost"):
        if k in raw:
            out[k] = _number(raw, k, positive=False, where="parameters.")
            if not 0 <= out[k] < 0.5:
                raise LayoutError(f"parameters.{k}", f"must lie in [0, 0.5), got {out[k]!r}")
    if "dip_deg" in raw:
        out["dip_deg"] = _number(raw, "dip_deg", where="parameters.")
        if out["dip_deg"] > 90:
            raise LayoutError("parameters.dip_deg", f"must lie in (0, 90], got {out['dip_deg']!r}")
    out["unit"] = _unit(raw, "unit", LENGTH_UNITS_M, "dm", where="parameters.")
    return out


def parse_layout(text: str, name: str) -> Layout:
    """A ``Layout`` from a layout file's text (``name``: the layout's name, e.g. the file stem)."""
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise LayoutError("toml", str(err)) from None
    unknown = sorted(set(table) - set(KEYS))
    if unknown:
        raise LayoutError(unknown[0], "unknown key; known: " + ", ".join(KEYS))
    metre = LENGTH_UNITS_M[_unit(table, "length_unit", LENGTH_UNITS_M, "mm")]
    kg = MASS_UNITS_KG[_unit(table, "mass_unit", MASS_UNITS_KG, "kg")]
    name = table.get("name", name)
    if not isinstance(name, str) or not name.strip() or name == "as_tested" or len(name) > 93:
        # 93: stored as "greedy:NAME" in a column of 100 characters too
        raise LayoutError("name", f"must be a text of at most 93 characters other than 'as_tested', got {name!r}")
    out: dict = dict(name=name.strip())
    per_level = [k for k in ("levels", "first_level", "last_level", "level_spacing", "markers_per_level",
                             "marker_spacing", "centre") if k in table]
    if "markers" in table:
        if per_level:
            raise LayoutError("markers", f"give either markers or levels with markers_per_level, not both "
                              f"({per_level[0]} is given too)")
        out["markers_m"] = _markers(table, metre)
    else:
        out["levels_m"] = _levels(table, metre)
        for key in ("markers_per_level", "marker_spacing"):
            if key not in table:
                raise LayoutError(key, "missing (or give markers = [[x, z], ...])")
        out["markers_per_level"] = _number(table, "markers_per_level", integer=True)
        out["marker_spacing_m"] = _number(table, "marker_spacing") * metre
        centre = table.get("centre", "flow_axis")
        if centre not in CENTRES:
            raise LayoutError("centre", f"must be one of {', '.join(CENTRES)}, got {centre!r}")
        out["centre"] = centre
        if len(out["levels_m"]) * out["markers_per_level"] > MAX_MARKERS:
            raise LayoutError("markers_per_level", f"gives more than {MAX_MARKERS} markers")
    for key, target, scale in (("step_mass", "step_mass_kg", kg), ("total_mass", "total_mass_kg", kg),
                               ("bulk_density_kg_m3", "bulk_density_kg_m3", 1.0),
                               ("model_thickness", "model_thickness_m", metre)):
        if key in table:
            out[target] = _number(table, key) * scale
    if "repetitions" in table:
        out["repetitions"] = _number(table, "repetitions", integer=True)
    step, total = out.get("step_mass_kg"), out.get("total_mass_kg")
    if step is not None and total is not None:
        if step > total:
            raise LayoutError("step_mass", f"must not exceed total_mass ({total / kg:g}), got {step / kg:g}")
        if total / step > MAX_STEPS:
            raise LayoutError("step_mass", f"gives {math.ceil(total / step)} steps; at most {MAX_STEPS}")
    if "parameters" in table:
        out["parameters"] = _parameters(table["parameters"])
    return Layout(**out)
