"""What a theoretical grid covers and holds: the ``Scene``.

A scene is a regular x-z grid (in the fit's length unit L), the variables to compute on it
(``VARIABLES``), the draw heights whose IEZ outlines it carries, and an optional cutoff
on ln Q0 beyond which derived variables are not evaluated (``pipeline.grids.compute``).
``Scene.key()`` is a stable hash of all of it, stored in the written file for change
detection. Scenes come from ``default_scene`` (marker domain and tested draw heights)
or from a TOML file (``Scene.from_toml``), whose keys are the field names below.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pipeline.model.theory import TwoZoneParams, iez_outline

if TYPE_CHECKING:
    from pipeline.grids.dataset import SchemeGridInputs

VARIABLES = ("log_discharge", "zone", "velocity_x", "velocity_z", "iez")
DEFAULT_CELLS_LONG_SIDE = 400  # default resolution: cells along the longer side of the domain
_SCENE_FORMAT = 1  # part of the key: bump when the meaning of a field changes


@dataclass(frozen=True)
class Scene:
    """A regular grid of ``z_count`` levels x ``x_count`` columns, and what to compute on it.

    x_min, x_max : horizontal extent [L] (x_max > x_min); x_count >= 2 columns.
    z_min, z_max : heights above the drawpoint [L], 0 < z_min < z_max; z_count >= 2 levels.
    variables : subset of ``VARIABLES`` (stored in that order, whatever order is given).
    heights : draw heights [L] > 0 of the IEZ outlines (sorted, duplicates dropped); needed
        for ``iez``, and they set the skip cutoff of derived variables.
    max_log_discharge : cutoff on ln Q0 [ln L**2]; derived variables are not evaluated where
        ln Q0 exceeds it. None: the largest apex ln Q_F of ``heights`` plus a margin.
    length_unit : the unit the scene is stated in; None means "the fit's unit". When given,
        ``compute_grid`` refuses a fit in another unit.
    """

    x_min: float
    x_max: float
    x_count: int
    z_min: float
    z_max: float
    z_count: int
    variables: tuple[str, ...] = VARIABLES
    heights: tuple[float, ...] = ()
    max_log_discharge: float | None = None
    length_unit: str | None = None

    def __post_init__(self) -> None:
        for name in ("x_min", "x_max", "z_min", "z_max"):
            object.__setattr__(self, name, _real(name, getattr(self, name)))
        for name in ("x_count", "z_count"):
            object.__setattr__(self, name, _count(name, getattr(self, name)))
        if not self.x_max > self.x_min:
            raise ValueError(f"x_max must exceed x_min, got x_min={self.x_min!r}, x_max={self.x_max!r}")
        if not 0.0 < self.z_min < self.z_max:
            raise ValueError(f"need 0 < z_min < z_max (the model is singular at the drawpoint, z = 0), "
                             f"got z_min={self.z_min!r}, z_max={self.z_max!r}")
        object.__setattr__(self, "variables", _variables(self.variables))
        object.__setattr__(self, "heights", _heights(self.heights))
        if "iez" in self.variables and not self.heights:
            raise ValueError("heights must not be empty when variables include 'iez'")
        if self.max_log_discharge is not None:
            object.__setattr__(self, "max_log_discharge", _real("max_log_discharge", self.max_log_discharge))
        if self.length_unit is not None and not isinstance(self.length_unit, str):
            raise ValueError(f"length_unit must be a string, got {self.length_unit!r}")

    @property
    def x(self) -> np.ndarray:
        """Column positions [L], float64."""
        return np.linspace(self.x_min, self.x_max, self.x_count)

    @property
    def z(self) -> np.ndarray:
        """Level heights [L], float64."""
        return np.linspace(self.z_min, self.z_max, self.z_count)

    @property
    def cells(self) -> int:
        return self.x_count * self.z_count

    def key(self) -> str:
        """SHA-256 of every field (exact float reprs): equal scenes, equal keys, in any process."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        text = json.dumps({"format": _SCENE_FORMAT, **fields}, sort_keys=True, allow_nan=False)
        return hashlib.sha256(text.encode()).hexdigest()

    def replace(self, **changes) -> Scene:
        """A copy with ``changes`` (field names; None values are ignored), validated again."""
        unknown = sorted(set(changes) - FIELD_NAMES)
        if unknown:
            raise ValueError(f"unknown scene key(s) {', '.join(unknown)}; known: {', '.join(sorted(FIELD_NAMES))}")
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    @classmethod
    def from_mapping(cls, values: Mapping, base: Scene | None = None, *, origin: str = "scene") -> Scene:
        """A scene from ``values`` (field names as keys); missing keys are taken from ``base``."""
        unknown = sorted(set(values) - FIELD_NAMES)
        if unknown:
            raise ValueError(f"{origin}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(FIELD_NAMES))}")
        merged = dataclasses.asdict(base) if base is not None else {}
        merged.update(values)
        missing = [f.name for f in dataclasses.fields(cls) if f.name not in merged and f.default is dataclasses.MISSING]
        if missing:
            raise ValueError(f"{origin}: missing key(s) {', '.join(missing)}")
        try:
            return cls(**merged)
        except ValueError as exc:
            raise ValueError(f"{origin}: {exc}") from None

    @classmethod
    def from_toml(cls, path: Path | str, base: Scene | None = None) -> Scene:
        """Read a scene from a TOML file of top-level keys named as the fields, e.g.::

            x_min = -5.0
            x_max = 9.0
            x_count = 1000
            z_min = 0.05
            z_max = 6.0
            z_count = 1000
            variables = ["log_discharge", "iez"]
            heights = [1.0, 2.5, 5.0]
            length_unit = "dm"

        Keys not in the file come from ``base`` (e.g. a scheme's ``default_scene``).
        Errors name the file and the key.
        """
        path = Path(path)
        try:
            values = tomllib.loads(path.read_text())
        except OSError as exc:
            raise ValueError(f"{path}: cannot read scene file: {exc.strerror or exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{path}: not valid TOML: {exc}") from None
        return cls.from_mapping(values, base, origin=str(path))


FIELD_NAMES = frozenset(f.name for f in dataclasses.fields(Scene))


def _real(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def _count(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 2:
        raise ValueError(f"{name} must be an integer >= 2, got {value!r}")
    return int(value)


def _variables(value) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Iterable):
        raise ValueError(f"variables must be a list of names out of {', '.join(VARIABLES)}, got {value!r}")
    names = list(value)
    unknown = [v for v in names if v not in VARIABLES]
    if unknown:
        raise ValueError(f"variables: unknown name(s) {unknown!r}; known: {', '.join(VARIABLES)}")
    if not names:
        raise ValueError("variables must name at least one variable")
    return tuple(v for v in VARIABLES if v in names)


def _heights(value) -> tuple[float, ...]:
    if isinstance(value, str) or not isinstance(value, Iterable):
        raise ValueError(f"heights must be a list of numbers, got {value!r}")
    heights = sorted({_real("heights", h) for h in value})
    if heights and heights[0] <= 0.0:
        raise ValueError(f"heights must be > 0, got {heights[0]!r}")
    return tuple(heights)


def nice_step(approx: float) -> float:
    """The smallest of 1, 2, 2.5, 5 x 10**k that is >= ``approx`` > 0."""
    exponent = math.floor(math.log10(approx))
    for mantissa in (1.0, 2.0, 2.5, 5.0, 10.0):
        step = round(mantissa * 10.0**exponent, 12)
        if step >= approx * (1 - 1e-12):
            return step
    raise AssertionError("unreachable")  # pragma: no cover


def default_scene(params: TwoZoneParams, marker_extent: Sequence[float], heights: Iterable[float],
                  *, cells_long_side: int = DEFAULT_CELLS_LONG_SIDE) -> Scene:
    """All variables on a grid covering the markers and the IEZ outlines of ``heights``.

    marker_extent : (x_min, x_max, z_max) of the markers' start positions [L].
    heights : the tested draw heights [L] (e.g. those of the experimental IEZ); without
        any, the scene has no ``iez`` variables.
    The grid spacing is a round number (``nice_step``) giving about ``cells_long_side``
    cells along the longer side, the same in x and z; levels start one step above the
    drawpoint and x snaps outwards to multiples of the step.
    """
    x_lo, x_hi, z_top = (float(v) for v in marker_extent)
    heights = _heights(heights)
    if heights:
        z_top = max(z_top, heights[-1])
        levels = np.linspace(0.0, heights[-1], 257)[1:]
        left, right = iez_outline(np.asarray(heights)[:, None], levels[None, :], params)
        if np.isfinite(left).any():
            x_lo, x_hi = min(x_lo, float(np.nanmin(left))), max(x_hi, float(np.nanmax(right)))
    if not (z_top > 0.0 and x_hi > x_lo):
        raise ValueError(f"marker extent {tuple(marker_extent)!r} spans no area")
    step = nice_step(max(x_hi - x_lo, z_top) / cells_long_side)
    i_lo, i_hi = math.floor(x_lo / step + 1e-9), math.ceil(x_hi / step - 1e-9)
    z_count = max(math.ceil(z_top / step - 1e-9), 2)
    return Scene(x_min=i_lo * step, x_max=i_hi * step, x_count=i_hi - i_lo + 1,
                 z_min=step, z_max=z_count * step, z_count=z_count, heights=heights,
                 variables=VARIABLES if heights else tuple(v for v in VARIABLES if v != "iez"))


# --- scene files -----------------------------------------------------------------------


class SceneError(ValueError):
    """A scene (file, overrides or unit) that cannot be used; the message names the key."""


_SCENE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


SCENE_HASH_CHARS = 12  # a scene without a name is named by this many hex digits of its key


def read_scene_file(path: Path) -> tuple[str | None, dict]:
    """The optional ``name`` of a scene file and its other keys (the Scene fields)."""
    import tomllib

    try:
        values = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise SceneError(f"{path}: cannot read scene file: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{path}: not valid TOML: {exc}") from None
    name = values.pop("name", None)
    if name is not None and not (isinstance(name, str) and _SCENE_NAME.match(name)):
        raise SceneError(f"{path}: name must be 1-64 letters, digits, '_', '-' or '.' (starting with a letter "
                         f"or digit), got {name!r}")
    return name, values


def scene_name(scene_file: Path | None = None, scene_overrides: dict | None = None) -> str | None:
    """The name a non-default scene's grid files carry: the file's ``name``, else the start
    of a hash of what was asked for (the file's keys and the overrides), so that every
    scheme's grid of one request shares one folder; None for the default scene."""
    import hashlib
    import json

    overrides = {k: v for k, v in (scene_overrides or {}).items() if v is not None}
    if scene_file is None and not overrides:
        return None
    name, values = read_scene_file(scene_file) if scene_file is not None else (None, {})
    asked = json.dumps({"scene": values, "overrides": overrides}, sort_keys=True, default=str)
    return name or hashlib.sha256(asked.encode()).hexdigest()[:SCENE_HASH_CHARS]


def scene_for(inputs: SchemeGridInputs, scene_file: Path | None = None, scene_overrides: dict | None = None) -> Scene:
    """The scheme's default scene updated by ``scene_file``, then ``scene_overrides`` (None ignored)."""
    try:
        scene = inputs.default_scene()
        if scene_file is not None:
            scene = Scene.from_mapping(read_scene_file(scene_file)[1], base=scene, origin=str(scene_file))
        scene = scene.replace(**(scene_overrides or {}))
    except ValueError as exc:
        raise SceneError(str(exc)) from None
    if scene.length_unit not in (None, inputs.length_unit):
        raise SceneError(f"the scene is in {scene.length_unit}, the fit of {inputs.label} in {inputs.length_unit}")
    return scene
