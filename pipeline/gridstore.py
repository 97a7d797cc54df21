"""Theoretical grids of the stored default fits, written as CF netCDF files.

The database side of ``pipeline.grids``: ``read_scheme_inputs`` reads a scheme's default
pooled fit, its experimental IEZ points and its tests' content hashes (from an Engine or
a Session, never committing); ``write_grids`` computes and writes the files of many
schemes (computed in parallel threads, written by one writer) unless the file on disk was
made from the same inputs and scene (compared through the global attributes
``parameters_sha256`` and ``scene_key`` before anything is computed; an unchanged file is
not opened for writing, so its mtime and inode stay). ``write_scheme_grid`` does one
scheme, ``write_default_grids`` every scheme; ``grid_command`` is the ``drawlab grid`` body.
Lengths in the files are in the fit's length unit (the database stores m).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import os
import re
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

# xarray imports dask (and distributed, with the dask extra) lazily, at a first netCDF write
# or chunk check; two grid tasks in threads doing that first import at once saw a half-made
# module ("module 'dask' has no attribute 'utils'"). Importing them here, under this module's
# import lock, makes it happen once.
with contextlib.suppress(ImportError):
    import dask.base  # noqa: F401
    import distributed  # noqa: F401
from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session

from models import IEZBoundaryPoint, Marker, Scheme, Test, scheme_label
from models.analysis import default_fit_of
from pipeline.fits.observations import LENGTH_UNITS_M
from pipeline.grids import GridCounters, add_experimental_iez, compute_grid
from pipeline.plan import default_grid_name
from pipeline.provenance import GRID_SOURCES, code_version, combined_sha256
from pipeline.scene import Scene, default_scene
from pipeline.tempfiles import replacing
from pipeline.theory import TwoZoneParams

GRID_FORMAT = "1"  # bump when the file layout changes: every file is rewritten
_FLOW = ("alpha", "beta", "alpha1", "beta1", "f")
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


@dataclass(frozen=True)
class GridOutcome:
    """What happened to one scheme's grid: written, unchanged, skipped-no-fit or failed."""

    label: str
    dip_deg: float
    ore_width_m: float
    status: str
    path: Path | None
    seconds: float
    reason: str = ""
    work: GridCounters | None = None


def grid_code_version() -> str:
    """The model code's version (``code_version``) plus a digest of the grid modules."""
    digest = hashlib.sha256()
    here = Path(__file__).resolve().parent
    for name in GRID_SOURCES:
        digest.update((here / name).read_bytes())
    return f"{code_version()}+{digest.hexdigest()[:12]}"


def grid_path(out_dir: Path | str, dip_deg: float, width_m: float, scene_name: str | None = None) -> Path:
    """``OUT/grids/drawlab_grid_dip55_width0.40m.nc``: dip in degrees, width in m.

    A grid of a scene other than the default one (``scene_name`` given) goes to a folder
    of that scene, ``OUT/grids/scene-NAME/drawlab_grid_dip55_width0.40m.nc``, so
    ``drawlab run`` never replaces it (and exports and the report, which read the default
    grids in ``OUT/grids/``, do not mix it in).
    """
    folder = Path(out_dir) / "grids" / (f"scene-{scene_name}" if scene_name else "")
    return folder / default_grid_name(dip_deg, width_m)


@contextlib.contextmanager
def _session(bind: Engine | Session) -> Iterator[Session]:
    if isinstance(bind, Session):
        yield bind
        return
    with Session(bind) as session:
        yield session


def read_scheme_inputs(bind: Engine | Session, scheme_id: int) -> SchemeGridInputs:
    """A scheme's default pooled fit, pooled experimental IEZ, tests and marker domain."""
    with _session(bind) as session:
        scheme = session.get(Scheme, scheme_id)
        if scheme is None:
            raise LookupError(f"no scheme with id {scheme_id}")
        fit = session.scalars(default_fit_of(scheme_id)).first()
        tests = session.execute(select(Test.test_id, Test.content_sha256).where(Test.scheme_id == scheme_id)
                                .order_by(Test.test_id)).all()
        points = session.execute(
            select(IEZBoundaryPoint.height_m, IEZBoundaryPoint.z_m, IEZBoundaryPoint.x_left_m,
                   IEZBoundaryPoint.x_right_m)
            .where(IEZBoundaryPoint.scheme_id == scheme_id, IEZBoundaryPoint.source == "experimental",
                   IEZBoundaryPoint.test_pk.is_(None))
            .order_by(IEZBoundaryPoint.height_m, IEZBoundaryPoint.z_m)).all()
        extent = session.execute(
            select(func.min(Marker.x0_m), func.max(Marker.x0_m), func.max(Marker.z0_m))
            .join(Test, Test.id == Marker.test_pk).where(Test.scheme_id == scheme_id)).one()
    unit = fit.length_unit if fit is not None else "dm"
    m = LENGTH_UNITS_M[unit]
    cols = [np.array(c, dtype=float) / m for c in (zip(*points) if points else [[]] * 4)]
    cols[0], cols[1] = np.round(cols[0], 9), np.round(cols[1], 9)  # heights and levels: 2.2, not 2.1999999999999997
    params = None
    if fit is not None and fit.status != "failed" and None not in [getattr(fit, k) for k in (*_FLOW, "z_l")]:
        params = TwoZoneParams(*(getattr(fit, k) for k in _FLOW), z_l=fit.z_l, dip_deg=scheme.dip_deg)
    marker_extent = tuple(round(v / m, 12) if v is not None else 0.0 for v in extent)
    return SchemeGridInputs(
        scheme.id, scheme.dip_deg, scheme.ore_width_m, unit, None if fit is None else fit.method,
        None if fit is None else fit.status, params, tuple(t for t, _ in tests), tuple(h for _, h in tests),
        ExperimentalIEZ(*cols), marker_extent)


def read_all_inputs(bind: Engine | Session) -> list[SchemeGridInputs]:
    """Every scheme's inputs, steepest and widest first."""
    with _session(bind) as session:
        ids = session.execute(select(Scheme.id).order_by(Scheme.dip_deg.desc(), Scheme.ore_width_m.desc())).scalars()
        return [read_scheme_inputs(session, i) for i in list(ids)]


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


#: The netCDF-C/HDF5 libraries are not thread-safe (concurrent use in grid tasks running
#: in threads crashed the process): every netCDF read or write in drawlab holds this lock.
NETCDF_LOCK = threading.RLock()


def write_grid(ds: xr.Dataset, path: Path | str) -> Path:
    """Write ``ds`` to ``path`` (netCDF4, uncompressed), atomically: a new file replaces the old."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with replacing(path) as tmp, NETCDF_LOCK:
        ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=encoding_for(ds))
    return path


def stored_keys(path: Path) -> tuple[str, str, str] | None:
    """(parameters_sha256, scene_key, grid_code_version) of an existing grid file, None if unreadable."""
    if not path.is_file():
        return None
    try:
        with NETCDF_LOCK, xr.open_dataset(path, engine="netcdf4", cache=False) as ds:
            return tuple(str(ds.attrs[k]) for k in ("parameters_sha256", "scene_key", "grid_code_version"))
    except (OSError, KeyError, ValueError):
        return None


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


def write_grid_if_changed(inputs: SchemeGridInputs, scene: Scene, path: Path, *, force: bool = False,
                          counters: GridCounters | None = None) -> str:
    """Compute and write the grid unless ``path`` holds one of the same inputs and scene.

    Returns "written" or "unchanged" (then nothing was computed and the file not touched).
    """
    if not force and stored_keys(path) == _wanted_keys(inputs, scene):
        return "unchanged"
    write_grid(scheme_dataset(inputs, scene, counters), path)
    return "written"


def _outcome(inputs: SchemeGridInputs, status: str, path: Path | None, seconds: float, reason: str,
             work: GridCounters | None = None) -> GridOutcome:
    return GridOutcome(inputs.label, inputs.dip_deg, inputs.ore_width_m, status, path, seconds, reason, work)


def _grid_file(inputs: SchemeGridInputs, grids_dir: Path | str, name: str | None) -> Path:
    return Path(grids_dir) / grid_path(".", inputs.dip_deg, inputs.ore_width_m, name).relative_to("grids")


def _written(inputs: SchemeGridInputs, scene: Scene, path: Path) -> str:
    return f"{scene.z_count} x {scene.x_count} grid ({inputs.length_unit}) written to {path.name}"


def _wanted_keys(inputs: SchemeGridInputs, scene: Scene) -> tuple[str, str, str]:
    """What ``stored_keys`` of an up-to-date file returns."""
    return inputs.parameters_sha256(), scene.key(), grid_code_version()


def _without_fit(inputs: SchemeGridInputs, t0: float) -> GridOutcome:
    reason = "no default fit" if inputs.fit_status is None else f"default fit {inputs.fit_status}"
    return _outcome(inputs, "skipped-no-fit", None, time.perf_counter() - t0, reason)


def _computed(inputs: SchemeGridInputs, scene: Scene) -> tuple[xr.Dataset, GridCounters, float]:
    """A worker thread's part: the dataset, its work counters and the seconds it took."""
    from pipeline.stopping import stoppable

    with stoppable():  # a Ctrl-C stops the computing threads as well as the writer
        t0 = time.perf_counter()
        work = GridCounters()
        return scheme_dataset(inputs, scene, work), work, time.perf_counter() - t0


WRITE_ATTEMPTS = 3  # a file that cannot be written for a moment (a reader holding it) is tried again
WRITE_RETRY_S = 1.0


def _write_with_retries(ds: xr.Dataset, path: Path) -> None:
    for attempt in range(1, WRITE_ATTEMPTS + 1):
        try:
            write_grid(ds, path)
            return
        except PermissionError:  # not transient
            raise
        except OSError:
            if attempt == WRITE_ATTEMPTS:
                raise
            time.sleep(WRITE_RETRY_S)


def write_grids(bind: Engine | Session, scheme_ids: Iterable[int], grids_dir: Path | str, *,
                scene_file: Path | None = None, scene_overrides: dict | None = None, force: bool = False,
                workers: int | None = None) -> Iterator[GridOutcome]:
    """The grid files of ``scheme_ids`` in ``grids_dir``; yields one outcome per scheme, in order.

    The inputs are read in one session first. Grids whose file holds the same inputs and
    scene are "unchanged" (nothing computed, the file untouched); schemes without a usable
    default fit "skipped-no-fit". The others are computed in ``workers`` threads (default:
    one per core, at most 4), holding no lock, and written here, one at a time: this
    generator is the only writer. A scheme whose computation or file fails is "failed" with
    its reason and the others go on. A SceneError (an unusable scene) is raised before
    anything is computed. The file names are ``grid_path``'s, with the scene's name when a
    scene file or overrides are given.
    """
    name = scene_name(scene_file, scene_overrides)
    with _session(bind) as session:
        all_inputs = [read_scheme_inputs(session, i) for i in scheme_ids]
    decided: list[GridOutcome | tuple[SchemeGridInputs, Scene, Path]] = []
    for inputs in all_inputs:  # every scene checked before anything is computed
        t0 = time.perf_counter()
        if inputs.params is None:
            decided.append(_without_fit(inputs, t0))
            continue
        scene = scene_for(inputs, scene_file, scene_overrides)
        path = _grid_file(inputs, grids_dir, name)
        if not force and stored_keys(path) == _wanted_keys(inputs, scene):
            decided.append(_outcome(inputs, "unchanged", path, time.perf_counter() - t0,
                                    "fit parameters and scene unchanged", GridCounters()))
        else:
            decided.append((inputs, scene, path))
    jobs = [d for d in decided if isinstance(d, tuple)]
    n_threads = max(1, min(len(jobs), workers or min(os.cpu_count() or 1, 4)))
    with ThreadPoolExecutor(n_threads, thread_name_prefix="drawlab-grid") as pool:
        pending = {id(d): pool.submit(_computed, d[0], d[1]) for d in jobs}
        try:
            for d in decided:
                if not isinstance(d, tuple):
                    yield d
                    continue
                inputs, scene, path = d
                try:
                    ds, work, seconds = pending[id(d)].result()
                    t0 = time.perf_counter()
                    _write_with_retries(ds, path)
                    seconds += time.perf_counter() - t0
                except Exception as exc:  # one scheme's failure must not stop the others
                    why = f"cannot write: {exc}" if isinstance(exc, PermissionError) else f"{type(exc).__name__}: {exc}"
                    yield _outcome(inputs, "failed", path, 0.0, why)
                    continue
                yield _outcome(inputs, "written", path, seconds, _written(inputs, scene, path), work)
        finally:  # stopped or abandoned: nothing more is computed
            for future in pending.values():
                future.cancel()


def write_scheme_grid(bind: Engine | Session, scheme_id: int, grids_dir: Path | str, *,
                      scene_file: Path | None = None, scene_overrides: dict | None = None,
                      force: bool = False) -> GridOutcome:
    """One scheme's grid file in ``grids_dir`` (``write_grids`` for one scheme).

    Status "written", "unchanged" (nothing computed) or "skipped-no-fit"; raises
    SceneError for an unusable scene and, unlike ``write_grids``, whatever the computation
    or the file raises.
    """
    t0 = time.perf_counter()
    inputs = read_scheme_inputs(bind, scheme_id)
    if inputs.params is None:
        return _without_fit(inputs, t0)
    scene = scene_for(inputs, scene_file, scene_overrides)
    path = _grid_file(inputs, grids_dir, scene_name(scene_file, scene_overrides))
    work = GridCounters()
    status = write_grid_if_changed(inputs, scene, path, force=force, counters=work)
    reason = _written(inputs, scene, path) if status == "written" else "fit parameters and scene unchanged"
    return _outcome(inputs, status, path, time.perf_counter() - t0, reason, work)


def write_default_grids(engine: Engine | Session, out_dir: Path | str, echo: Callable[[str], object] = print, *,
                        scene_file: Path | None = None, scene_overrides: dict | None = None,
                        labels: list[str] | None = None, force: bool = False) -> list[GridOutcome]:
    """One grid per scheme under ``out_dir/grids`` (``write_grids``), steepest and widest first.

    The scene is each scheme's ``default_scene``, with the keys of ``scene_file`` and then
    ``scene_overrides`` (Scene field names; None values ignored) replacing its own.
    ``labels`` restricts the schemes (``D55-W40`` style). A scheme whose grid fails is
    reported as "failed" and the others go on; a SceneError is raised.
    """
    with _session(engine) as session:
        schemes = session.execute(select(Scheme.id, Scheme.dip_deg, Scheme.ore_width_m)
                                  .order_by(Scheme.dip_deg.desc(), Scheme.ore_width_m.desc())).all()
    chosen = [i for i, dip, width in schemes if labels is None or scheme_label(dip, width) in labels]
    outcomes = []
    for outcome in write_grids(engine, chosen, Path(out_dir) / "grids", scene_file=scene_file,
                               scene_overrides=scene_overrides, force=force):
        outcomes.append(outcome)
        echo(f"{outcome.label}: {outcome.status} ({outcome.reason}, {outcome.seconds:.2f} s)")
    return outcomes


_LABEL = re.compile(r"^D(\d+(?:\.\d+)?)-W(\d+(?:\.\d+)?)$", re.IGNORECASE)


def grid_command(scheme: str | None, scene_file: Path | None, db: str | None, out: Path,
                 **scene_overrides) -> int:
    """``drawlab grid [--scheme D55-W40] [--scene FILE]``: write the grids; the exit status.

    ``scheme`` is a label (dip in degrees, width in cm); None: every scheme. The scene is
    each scheme's default scene, updated by ``scene_file`` and ``scene_overrides`` (Scene
    field names, e.g. x_count=1000; None values ignored). Exit status 0 when every grid was
    written or unchanged, 1 when a grid failed or the scheme has no usable fit, 2 for
    usage errors (unknown scheme, bad scene).
    """
    from pipeline import db as dbmod

    def err(message: str) -> None:
        print(f"error: {message}", file=sys.stderr)

    if scheme is not None and not _LABEL.match(scheme.strip()):
        err(f"--scheme {scheme!r} is not a label like D55-W40 (dip in degrees, ore width in cm)")
        return 2
    if scene_file is not None and not Path(scene_file).is_file():
        err(f"scene file {scene_file} does not exist")
        return 2
    engine = dbmod.make_engine(dbmod.resolve_url(db))
    try:
        dbmod.upgrade_to_head(engine)
        known = [i.label for i in read_all_inputs(engine)]
        wanted = None
        if scheme is not None:
            m = _LABEL.match(scheme.strip())
            wanted = [scheme_label(float(m.group(1)), float(m.group(2)) / 100)]
            if wanted[0] not in known:
                err(f"no scheme {scheme} in the database (known: {', '.join(known) or 'none; run drawlab run first'})")
                return 2
        elif not known:
            err("no schemes in the database (run drawlab run first)")
            return 1
        try:
            outcomes = write_default_grids(engine, out, scene_file=scene_file, scene_overrides=scene_overrides,
                                           labels=wanted)
        except SceneError as exc:
            err(str(exc))
            return 2
    finally:
        engine.dispose()
    bad = [o for o in outcomes if o.status == "failed" or (scheme is not None and o.status == "skipped-no-fit")]
    return 1 if bad else 0
