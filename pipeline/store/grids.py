"""Theoretical grids of the stored default fits, written as CF netCDF files.

The database and file side of ``pipeline.grids.compute``: ``read_scheme_inputs`` reads a scheme's
default pooled fit, its experimental IEZ points and its tests' content hashes (from an
Engine or a Session, never committing); ``write_grids`` computes and writes the files of
many schemes (computed in parallel threads, written by one writer) unless the file on
disk was made from the same inputs and scene (compared through the global attributes
``parameters_sha256`` and ``scene_key`` before anything is computed; an unchanged file is
not opened for writing, so its mtime and inode stay). ``write_scheme_grid`` does one
scheme, ``write_default_grids`` every scheme. Lengths in the files are in the fit's length
unit (the database stores m).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr
from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session

from models import IEZBoundaryPoint, Marker, Scheme, Test
from models.analysis import default_fit_of
from pipeline.core.names import default_grid_name, scheme_label
from pipeline.core.units import LENGTH_UNITS_M
from pipeline.grids.compute import GridCounters
from pipeline.grids.dataset import ExperimentalIEZ, SchemeGridInputs, encoding_for, grid_code_version, scheme_dataset
from pipeline.grids.scene import Scene, scene_for, scene_name
from pipeline.model.theory import TwoZoneParams
from pipeline.store.netcdf import NETCDF_LOCK, write_netcdf

_FLOW = ("alpha", "beta", "alpha1", "beta1", "f")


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


def write_grid(ds: xr.Dataset, path: Path | str) -> Path:
    """Write ``ds`` to ``path`` (netCDF4, uncompressed), atomically: a new file replaces the old."""
    return write_netcdf(ds, path, encoding_for(ds))


def stored_keys(path: Path) -> tuple[str, str, str] | None:
    """(parameters_sha256, scene_key, grid_code_version) of an existing grid file, None if unreadable."""
    if not path.is_file():
        return None
    try:
        with NETCDF_LOCK, xr.open_dataset(path, engine="netcdf4", cache=False) as ds:
            return tuple(str(ds.attrs[k]) for k in ("parameters_sha256", "scene_key", "grid_code_version"))
    except (OSError, KeyError, ValueError):
        return None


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
    return f"{scene.z_count} x {scene.x_count} grid ({inputs.length_unit}) written to {path}"  # a scene's folder too


def _wanted_keys(inputs: SchemeGridInputs, scene: Scene) -> tuple[str, str, str]:
    """What ``stored_keys`` of an up-to-date file returns."""
    return inputs.parameters_sha256(), scene.key(), grid_code_version()


def _without_fit(inputs: SchemeGridInputs, t0: float) -> GridOutcome:
    reason = "no default fit" if inputs.fit_status is None else f"default fit {inputs.fit_status}"
    return _outcome(inputs, "skipped-no-fit", None, time.perf_counter() - t0, reason)


def _computed(inputs: SchemeGridInputs, scene: Scene) -> tuple[xr.Dataset, GridCounters, float]:
    """A worker thread's part: the dataset, its work counters and the seconds it took."""
    from pipeline.core.stopping import stoppable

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
        where = f": {outcome.path}" if outcome.status == "unchanged" else ""  # written: the reason says where
        echo(f"{outcome.label}: {outcome.status} ({outcome.reason}, {outcome.seconds:.2f} s){where}")
    return outcomes
