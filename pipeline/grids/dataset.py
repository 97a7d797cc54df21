"""A scheme's theoretical grid as a dataset: what it is made from and its provenance.

``SchemeGridInputs`` is everything a scheme's grid is made from (read by
``pipeline.store.grids``); ``scheme_dataset`` computes its grid on a scene
(``pipeline.grids.compute``) and adds the experimental IEZ points and the keys that say
whether a file on disk is up to date; ``encoding_for`` is the netCDF encoding of it.
Lengths are in the fit's length unit.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass

import numpy as np
import xarray as xr

from pipeline.core.names import scheme_label
from pipeline.core.provenance import code_version, combined_sha256, grid_sources
from pipeline.grids.compute import GridCounters, add_experimental_iez, compute_grid
from pipeline.grids.scene import Scene, default_scene
from pipeline.model.theory import TwoZoneParams

GRID_FORMAT = "1"  # bump when the file layout changes: every file is rewritten
_NO_FILL = {"_FillValue": None}
_NAN_FILL = {"dtype": "float64", "_FillValue": np.nan}


@dataclass(frozen=True)
class ExperimentalIEZ:
    """Pooled experimental IEZ points of a scheme [fit unit], sorted by height then level."""

    height: np.ndarray
    z: np.ndarray
    x_left: np.ndarray
    x_right: np.ndarray


@dataclass(frozen=True)
class SchemeGridInputs:
    """All a scheme's grid is made from. ``params`` is None when no usable default fit exists."""

    scheme_id: int
    dip_deg: float
    ore_width_m: float
    length_unit: str
    fit_method: str | None
    fit_status: str | None
    params: TwoZoneParams | None
    test_ids: tuple[str, ...]
    tests_content_sha256: tuple[str, ...]  # in the order of test_ids
    experimental: ExperimentalIEZ
    marker_extent: tuple[float, float, float]  # (x_min, x_max, z_max) of the markers [fit unit]

    @property
    def label(self) -> str:
        return scheme_label(self.dip_deg, self.ore_width_m)

    def parameters_sha256(self) -> str:
        """Hash of the fit (exact values), its unit and method, the tests, points and grid code."""
        e = self.experimental
        points = hashlib.sha256(np.concatenate([e.height, e.z, e.x_left, e.x_right]).tobytes()).hexdigest()
        values = [] if self.params is None else [repr(v) for v in dataclasses.astuple(self.params)]
        return combined_sha256(GRID_FORMAT, grid_code_version(), self.length_unit, str(self.fit_method),
                               *values, *self.tests_content_sha256, points)

    def default_scene(self) -> Scene:
        """The scheme's default scene: the marker domain and the tested draw heights."""
        return default_scene(self.params, self.marker_extent, np.unique(self.experimental.height))


def grid_code_version() -> str:
    """The model code's version (``code_version``) plus a digest of the grid modules."""
    digest = hashlib.sha256()
    for path in grid_sources():
        digest.update(path.read_bytes())
    return f"{code_version()}+{digest.hexdigest()[:12]}"


def scheme_dataset(inputs: SchemeGridInputs, scene: Scene, counters: GridCounters | None = None) -> xr.Dataset:
    """The grid of a scheme with its provenance attributes and experimental points."""
    ds = compute_grid(inputs.params, scene, length_unit=inputs.length_unit, counters=counters)
    e = inputs.experimental
    ds = add_experimental_iez(ds, e.height, e.z, e.x_left, e.x_right, length_unit=inputs.length_unit)
    ds.attrs.update(
        title=f"{ds.attrs['title']}, ore width {inputs.ore_width_m:g} m (scheme {inputs.label})",
        scheme=inputs.label, ore_width_m=float(inputs.ore_width_m), fit_method=inputs.fit_method,
        fit_status=inputs.fit_status, test_ids=" ".join(inputs.test_ids),
        tests_content_sha256=" ".join(inputs.tests_content_sha256),
        scene_key=scene.key(), parameters_sha256=inputs.parameters_sha256(), grid_code_version=grid_code_version(),
    )
    return ds


def encoding_for(ds: xr.Dataset) -> dict:
    """Explicit netCDF encodings: no fill on coordinates, float64 ln Q0, int8 zone, NaN fills."""
    encoding = {name: dict(_NO_FILL) for name in ds.coords}
    for name, var in ds.data_vars.items():
        if name == "log_discharge" or name.startswith("exp_") or name.startswith("iez_apex"):
            encoding[name] = {"dtype": "float64", "_FillValue": None}
        elif name == "zone":
            encoding[name] = {"dtype": "int8", "_FillValue": None}
        else:
            encoding[name] = dict(_NAN_FILL)
    return encoding
