"""Theoretical grids: exactness against the theory, the work skipped, CF files, change detection."""

from __future__ import annotations

import dataclasses
import inspect
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr
from hypothesis import given, settings
from hypothesis import strategies as st
from sqlalchemy import text, update

import pipeline.grids.compute as grids
import pipeline.model.theory.discharge as discharge
from models.analysis import FitResult as FitRow
from pipeline.grids.compute import GridCounters, compute_grid, skip_cutoff
from pipeline.grids.scene import VARIABLES, Scene, SceneError, default_scene, scene_name
from pipeline.labfiles.simulated import simulate_batch
from pipeline.model.synthetic import table1_schemes
from pipeline.model.theory import TwoZoneParams, iez_outline, log_apex_discharge, log_discharge, velocity
from pipeline.publish.grids import grid_command
from pipeline.store.analysis import analyse_database
from pipeline.store.db import make_engine
from pipeline.store.grids import grid_path, read_all_inputs, write_default_grids, write_grid, write_scheme_grid
from pipeline.store.ingest import ingest_paths
from tests.theory.strategies import TABLE1_55_40, moderate_params, params

BIN = Path(sys.executable).parent
HEIGHTS = (0.5, 1.0, 2.0, 3.0, 4.0, 5.5)  # dm, below and above z_l = 2.5
SCENE = Scene(x_min=-4.0, x_max=7.0, x_count=111, z_min=0.05, z_max=6.0, z_count=120, heights=HEIGHTS)
# compliance-checker's only complaint we accept: it takes every axis="X" variable for a longitude
ACCEPTED_MEDIUM = {"§4.2 Longitude Coordinate"}


def quiet(_):
    pass


def theory_grid(p, scene):
    with np.errstate(all="ignore"):
        return log_discharge(scene.x[None, :], scene.z[:, None], p)


# --- exactness against pipeline.model.theory ------------------------------------------------


@st.composite
def scenes(draw, p):
    lo = draw(st.floats(1e-3, 2.0)) * p.z_l
    hi = lo * draw(st.floats(1.01, 4.0))
    half_width = draw(st.floats(0.1, 5.0)) * p.z_l
    centre = draw(st.floats(-1.0, 1.0)) * p.z_l
    return Scene(x_min=centre - half_width, x_max=centre + half_width, x_count=draw(st.integers(2, 30)),
                 z_min=lo, z_max=hi, z_count=draw(st.integers(2, 30)), variables=("log_discharge",))


@settings(max_examples=150, deadline=None)
@given(data=st.data(), p=params())
def test_log_discharge_equals_theory_bit_for_bit(data, p):
    scene = data.draw(scenes(p))
    with np.errstate(all="ignore"):
        grid = compute_grid(p, scene, length_unit="dm").log_discharge.values
    assert grid.dtype == np.float64
    assert np.array_equal(grid, theory_grid(p, scene), equal_nan=True)


@settings(max_examples=60, deadline=None)
@given(data=st.data(), p=moderate_params)
def test_velocities_equal_theory_where_evaluated_and_fill_elsewhere(data, p):
    scene = data.draw(scenes(p)).replace(variables=VARIABLES, heights=(p.z_l * 0.5, p.z_l * 2.0))
    ds = compute_grid(p, scene, length_unit="dm")
    cutoff = skip_cutoff(p, scene)
    evaluated = ds.log_discharge.values <= cutoff
    v_x, v_z = velocity(scene.x[None, :], scene.z[:, None], p)
    for name, want in (("velocity_x", v_x), ("velocity_z", v_z)):
        got = ds[name].values
        assert np.isnan(got[~evaluated]).all()
        np.testing.assert_allclose(got[evaluated], want[evaluated], rtol=1e-11, atol=1e-300)


def test_zone_flags():
    ds = compute_grid(TABLE1_55_40, SCENE, length_unit="dm")
    zone = ds.zone
    assert zone.dtype == np.int8 and dict(zip(zone.flag_meanings.split(), zone.flag_values)) == {
        "zone_A_free_flow": 1, "zone_B_wall_influenced": 2}
    assert (zone.values == np.where(SCENE.z > TABLE1_55_40.z_l, 2, 1)[:, None]).all()


def test_outlines_equal_iez_outline_and_sit_on_the_apex_discharge():
    p = TABLE1_55_40
    ds = compute_grid(p, SCENE, length_unit="dm")
    h = np.asarray(HEIGHTS)[:, None]
    left, right = iez_outline(h, SCENE.z[None, :], p)
    assert np.array_equal(ds.iez_x_left.values, left, equal_nan=True)
    assert np.array_equal(ds.iez_x_right.values, right, equal_nan=True)
    on = np.isfinite(ds.iez_x_left.values)
    assert (on <= (SCENE.z[None, :] <= h)).all() and on[SCENE.z[None, :] < h].all()
    # at z == h itself iez_outline may round w = s**2 to -1 ulp (NaN): its behaviour, kept
    ln_apex = np.broadcast_to(ds.iez_apex_log_discharge.values[:, None], on.shape)[on]
    np.testing.assert_array_equal(ds.iez_apex_log_discharge.values, log_apex_discharge(HEIGHTS, p))
    z = np.broadcast_to(SCENE.z[None, :], on.shape)[on]
    for side in (ds.iez_x_left.values[on], ds.iez_x_right.values[on]):
        np.testing.assert_allclose(log_discharge(side, z, p), ln_apex, rtol=0, atol=1e-10)


# --- the work skipped, counted ---------------------------------------------------------


def test_variables_not_asked_for_are_not_computed():
    work = GridCounters()
    ds = compute_grid(TABLE1_55_40, SCENE.replace(variables=["log_discharge"]), length_unit="dm", counters=work)
    assert list(ds.data_vars) == ["log_discharge"] and "height_of_draw" not in ds.coords
    assert work.cells == {"log_discharge": SCENE.cells} and work.outline_pairs == 0 and work.cells_skipped == 0

    work = GridCounters()
    ds = compute_grid(TABLE1_55_40, SCENE.replace(variables=["iez"]), length_unit="dm", counters=work)
    assert set(ds.data_vars) == {"iez_x_left", "iez_x_right", "iez_apex_x", "iez_apex_log_discharge"}
    assert work.cells == {}  # no cell of the grid touched, only levels and outline pairs
    assert work.outline_pairs == int((SCENE.z[None, :] <= np.asarray(HEIGHTS)[:, None]).sum())
    assert work.levels == SCENE.z_count


def test_velocities_skip_cells_outside_every_iez():
    p = TABLE1_55_40
    work = GridCounters()
    ds = compute_grid(p, SCENE, length_unit="dm", counters=work)
    cutoff = float(log_apex_discharge(max(HEIGHTS), p)) + grids.SKIP_MARGIN
    assert ds.attrs["velocity_cutoff_log_discharge"] == cutoff
    outside = ds.log_discharge.values > cutoff
    assert 0 < work.cells_skipped == outside.sum() < SCENE.cells
    assert work.cells["velocity_x"] == work.cells["velocity_z"] == SCENE.cells - outside.sum()
    assert np.isnan(ds.velocity_x.values[outside]).all() and np.isfinite(ds.velocity_x.values[~outside]).all()
    assert "not evaluated" in ds.velocity_x.attrs["comment"]
    # every outline point lies in the evaluated region
    assert (log_apex_discharge(np.asarray(HEIGHTS), p) < cutoff).all()

    tight = GridCounters()
    compute_grid(p, SCENE.replace(max_log_discharge=0.0), length_unit="dm", counters=tight)
    assert tight.cells_skipped > work.cells_skipped


def test_velocities_without_heights_or_cutoff_are_evaluated_everywhere_without_ln_q0():
    work = GridCounters()
    scene = SCENE.replace(variables=["velocity_z"], heights=[])
    compute_grid(TABLE1_55_40, scene, length_unit="dm", counters=work)
    assert work.cells == {"velocity_z": SCENE.cells} and work.cells_skipped == 0


def test_level_factors_once_per_level(monkeypatch):
    calls = []

    def counting(z, p):
        calls.append(np.size(z))
        return discharge.level_coefficients(z, p)

    monkeypatch.setattr(grids, "level_coefficients", counting)
    work = GridCounters()
    compute_grid(TABLE1_55_40, SCENE, length_unit="dm", counters=work)
    assert calls == [SCENE.z_count]  # one evaluation of z_count levels, not one per cell
    assert work.levels == SCENE.z_count
    assert work.zone_b_levels == int((SCENE.z > TABLE1_55_40.z_l).sum())


def _zone_b_lines():
    """(file, line) of the first statement of each zone B branch in the code a grid runs."""
    marks = [(discharge.level_coefficients, "u[in_b] = "), (grids._density_factors, "norm[b] = "),
             (discharge._combine_grid, "ib, ia = ")]
    lines = set()
    for fn, mark in marks:
        source, start = inspect.getsourcelines(fn)
        offset = next(i for i, line in enumerate(source) if mark in line)
        lines.add((inspect.getsourcefile(fn), start + offset))
    return lines


def _lines_run(fn):
    ran = set()

    def tracer(frame, event, arg):
        if event == "line":
            ran.add((frame.f_code.co_filename, frame.f_lineno))
        return tracer

    sys.settrace(tracer)
    try:
        fn()
    finally:
        sys.settrace(None)
    return ran


def test_a_scene_wholly_below_z_l_runs_no_zone_b_code():
    p = TABLE1_55_40
    below = Scene(x_min=-2.0, x_max=2.0, x_count=50, z_min=0.1, z_max=p.z_l, z_count=40, heights=(1.0, p.z_l))
    work = GridCounters()
    ran = _lines_run(lambda: compute_grid(p, below, length_unit="dm", counters=work))
    zone_b = _zone_b_lines()
    assert work.zone_b_levels == 0
    assert not ran & zone_b
    assert zone_b <= _lines_run(lambda: compute_grid(p, SCENE, length_unit="dm"))  # the probe works


# --- files --------------------------------------------------------------------------


def test_round_trip_through_a_file_is_identical_and_coordinates_have_no_fill(tmp_path):
    ds = compute_grid(TABLE1_55_40, SCENE, length_unit="dm")
    path = write_grid(ds, tmp_path / "g.nc")
    with xr.open_dataset(path, engine="netcdf4") as back:
        xr.testing.assert_identical(back.load(), ds)
        assert np.array_equal(back.log_discharge.values, theory_grid(TABLE1_55_40, SCENE))
    with netCDF4.Dataset(path) as nc:
        for name in ("x", "z", "height_of_draw"):
            assert "_FillValue" not in nc.variables[name].ncattrs(), name
        assert nc.variables["log_discharge"].dtype == np.float64
        assert nc.variables["zone"].dtype == np.int8 and "_FillValue" not in nc.variables["zone"].ncattrs()
        assert np.isnan(nc.variables["velocity_x"].getncattr("_FillValue"))
        assert nc.variables["x"].units == "dm" and nc.variables["z"].axis == "Z"


def compliance(path: Path) -> dict:
    result = subprocess.run([str(BIN / "compliance-checker"), "--test", "cf:1.8", "-c", "lenient", "-f", "json",
                             "-o", "-", str(path)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads(result.stdout[result.stdout.index("{"):])["cf:1.8"]
    return {level: {c["name"] for c in report[f"{level}_priorities"] if c["msgs"]}
            for level in ("high", "medium", "low")}


@pytest.fixture(scope="module")
def database(tmp_path_factory):
    """A SQLite file with one analysed scheme (55/40, two tests) and an unanalysed one."""
    folder = tmp_path_factory.mktemp("grids")
    simulate_batch(folder / "batch", [table1_schemes()[0]], repetitions=2, seed=7)
    url = f"sqlite:///{folder / 'drawlab.db'}"
    engine = make_engine(url)
    from pipeline.store.db import upgrade_to_head
    upgrade_to_head(engine)
    ingest_paths(engine, [folder / "batch"], echo=quiet, echo_err=quiet)
    analyse_database(engine, echo=quiet)
    with engine.begin() as c:
        c.execute(text("INSERT INTO scheme (dip_deg, ore_width_m, label) VALUES (40.0, 0.3, 'D40-W30')"))
    engine.dispose()
    return folder / "drawlab.db"


@pytest.fixture
def db(database, tmp_path):
    """A private copy of the analysed database, and its engine."""
    shutil.copy(database, tmp_path / "drawlab.db")
    engine = make_engine(f"sqlite:///{tmp_path / 'drawlab.db'}")
    yield engine
    engine.dispose()


def test_written_file_passes_cf_check_and_carries_provenance_and_points(db, tmp_path):
    outcomes = write_default_grids(db, tmp_path / "out", echo=quiet)
    assert [(o.label, o.status) for o in outcomes] == [("D55-W40", "written"), ("D40-W30", "skipped-no-fit")]
    path = outcomes[0].path
    assert path == tmp_path / "out" / "grids" / "drawlab_grid_dip55_width0.40m.nc"
    issues = compliance(path)
    assert issues["high"] == set() and issues["medium"] <= ACCEPTED_MEDIUM and issues["low"] == set()
    inputs = read_all_inputs(db)[0]
    with xr.open_dataset(path) as ds:
        a = ds.attrs
        assert a["Conventions"] == "CF-1.8" and "Zhang, Tao & Zhu" in a["references"]
        assert a["fit_method"] == "robust" and a["length_unit"] == "dm" and a["dip_deg"] == 55.0
        assert a["alpha"] == inputs.params.alpha and a["z_l"] == inputs.params.z_l
        assert a["tests_content_sha256"].split() == list(inputs.tests_content_sha256) and len(inputs.test_ids) == 2
        assert {"title", "source", "history", "drawlab_version", "scene_key", "parameters_sha256"} <= set(a)
        with db.connect() as c:
            rows = c.execute(text("SELECT height_m, z_m, x_left_m, x_right_m FROM iez_point WHERE source = "
                                  "'experimental' AND test_id IS NULL ORDER BY height_m, z_m")).all()
        assert ds.sizes["iez_point"] == len(rows) > 0
        np.testing.assert_allclose(ds.exp_x_left.values, [r[2] * 10 for r in rows], rtol=1e-12)
        np.testing.assert_allclose(ds.exp_height.values, [r[0] * 10 for r in rows], rtol=1e-12)
        assert set(np.unique(ds.exp_height.values)) == set(ds.height_of_draw.values)
        assert np.array_equal(ds.log_discharge.values, log_discharge(ds.x.values[None, :], ds.z.values[:, None],
                                                                       inputs.params))


def test_unchanged_inputs_and_scene_leave_the_file_alone(db, tmp_path, monkeypatch):
    out = tmp_path / "out"
    first = write_default_grids(db, out, echo=quiet)[0]
    before = os.stat(first.path)
    assert not first.work.nothing_computed

    def no_compute(*args, **kwargs):
        raise AssertionError("computed although nothing changed")

    monkeypatch.setattr("pipeline.grids.dataset.compute_grid", no_compute)
    again = write_default_grids(db, out, echo=quiet)[0]
    after = os.stat(first.path)
    assert again.status == "unchanged" and again.work.nothing_computed
    assert (after.st_mtime_ns, after.st_ino, after.st_size) == (before.st_mtime_ns, before.st_ino, before.st_size)
    monkeypatch.undo()

    assert write_default_grids(db, out, echo=quiet, scene_overrides={"x_count": 50})[0].status == "written"
    with db.begin() as c:
        c.execute(update(FitRow).where(FitRow.is_default.is_(True)).values(alpha=FitRow.alpha * 1.01))
    assert write_default_grids(db, out, echo=quiet, scene_overrides={"x_count": 50})[0].status == "written"
    assert write_default_grids(db, out, echo=quiet, scene_overrides={"x_count": 50})[0].status == "unchanged"


def test_write_scheme_grid_as_the_flow_calls_it(db, tmp_path):
    fitted, unfitted = (i.scheme_id for i in read_all_inputs(db))
    g = write_scheme_grid(db, fitted, tmp_path / "grids")
    assert g.status == "written" and g.path == grid_path(tmp_path, 55, 0.4) and g.path.is_file() and g.reason
    assert write_scheme_grid(db, fitted, tmp_path / "grids").status == "unchanged"
    g.path.write_bytes(b"not netCDF")  # a damaged file is rewritten
    assert write_scheme_grid(db, fitted, tmp_path / "grids").status == "written"
    with xr.open_dataset(g.path) as ds:
        assert ds.attrs["scheme"] == "D55-W40"
    g = write_scheme_grid(db, unfitted, tmp_path / "grids")
    assert (g.status, g.path, g.reason) == ("skipped-no-fit", None, "no default fit")


def test_grid_command(db, tmp_path, capsys):
    url = str(db.url)
    scene = tmp_path / "scene.toml"
    scene.write_text('name = "coarse"\nx_count = 64\nz_count = 32\nvariables = ["log_discharge", "iez"]\n'
                     'heights = [1.0, 3.0]\n')
    assert grid_command("D55-W40", scene, url, tmp_path / "out") == 0
    written = grid_path(tmp_path / "out", 55, 0.4, "coarse")
    assert written.parent.name == "scene-coarse" and f"written to {written}," in capsys.readouterr().out
    assert grid_command("D55-W40", scene, url, tmp_path / "out") == 0  # unchanged: it says where the file is
    line = capsys.readouterr().out.strip()
    assert line.startswith("D55-W40: unchanged (") and line.endswith(f" s): {written}")
    with xr.open_dataset(written) as ds:
        assert ds.sizes["x"] == 64 and ds.sizes["z"] == 32 and set(ds.height_of_draw.values) == {1.0, 3.0}
        assert "velocity_x" not in ds
    assert grid_command("D55-W40", scene, url, tmp_path / "out", z_count=40) == 0  # override after the file
    with xr.open_dataset(grid_path(tmp_path / "out", 55, 0.4, "coarse")) as ds:
        assert ds.sizes["z"] == 40
    assert grid_command("D40-W30", None, url, tmp_path / "out") == 1  # no usable fit
    assert grid_command("D10-W10", None, url, tmp_path / "out") == 2
    assert "known: D55-W40, D40-W30" in capsys.readouterr().err
    scene.write_text("x_count = 'many'\n")
    assert grid_command(None, scene, url, tmp_path / "out") == 2
    assert "x_count" in capsys.readouterr().err


# --- scenes -------------------------------------------------------------------------


def test_scene_from_toml_names_the_bad_key(tmp_path):
    path = tmp_path / "s.toml"
    good = "x_min = -1\nx_max = 1.5\nx_count = 10\nz_min = 0.1\nz_max = 3\nz_count = 5\nheights = [1]\n"
    path.write_text(good)
    assert Scene.from_toml(path) == Scene(-1.0, 1.5, 10, 0.1, 3.0, 5, heights=(1.0,))
    for bad, key in ((good.replace("x_count = 10", "x_count = 1"), "x_count"),
                     (good.replace("x_count = 10\n", ""), "x_count"),
                     (good + "colour = 'red'\n", "colour"),
                     (good + "variables = ['velocity']\n", "velocity"),
                     (good.replace("z_min = 0.1", "z_min = 0"), "z_min"),
                     (good.replace("heights = [1]", "heights = []"), "heights"),
                     ("x_min = ", "TOML")):
        path.write_text(bad)
        with pytest.raises(ValueError, match=key) as info:
            Scene.from_toml(path)
        assert str(path) in str(info.value)


def test_scene_key_is_stable_and_changes_with_every_field():
    a = Scene(-1.0, 1.0, 10, 0.1, 3.0, 5, variables=("iez", "zone"), heights=(2.0, 1.0, 2.0))
    b = Scene(-1, 1, 10, 0.1, 3, 5, variables=["zone", "iez"], heights=[1.0, 2.0])
    assert a == b and a.key() == b.key() and a.variables == ("zone", "iez") and a.heights == (1.0, 2.0)
    code = ("from pipeline.grids.scene import Scene; print(Scene(-1.0, 1.0, 10, 0.1, 3.0, 5, "
            "variables=('zone', 'iez'), heights=(1.0, 2.0)).key())")
    other_process = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert other_process.stdout.strip() == a.key()
    changes = dict(x_min=-2.0, x_max=2.0, x_count=11, z_min=0.2, z_max=4.0, z_count=6, variables=("zone",),
                   heights=(1.0,), max_log_discharge=3.0, length_unit="dm")
    keys = {a.replace(**{k: v}).key() for k, v in changes.items()}
    assert len(keys) == len(changes) and a.key() not in keys


def test_default_scene_covers_markers_and_outlines():
    p = TABLE1_55_40
    scene = default_scene(p, (-4.5, 8.4, 6.0), HEIGHTS)
    assert scene.x_min <= -4.5 and scene.x_max >= 8.4 and scene.z_max >= 6.0 and scene.z_min > 0
    assert scene.heights == HEIGHTS and scene.variables == VARIABLES
    left, right = iez_outline(np.asarray(HEIGHTS)[:, None], scene.z[None, :], p)
    assert np.nanmin(left) >= scene.x_min and np.nanmax(right) <= scene.x_max
    assert np.allclose(np.diff(scene.x), scene.z_min) and np.allclose(np.diff(scene.z), scene.z_min)
    assert "iez" not in default_scene(p, (-1, 1, 2), ()).variables


def test_grid_path_names_dip_and_width():
    assert grid_path("out", 55.0, 0.4).as_posix() == "out/grids/drawlab_grid_dip55_width0.40m.nc"
    assert grid_path("o", 52.5, 0.125).name == "drawlab_grid_dip52.5_width0.125m.nc"


def test_scene_in_another_unit_is_refused():
    with pytest.raises(ValueError, match="cm"):
        compute_grid(TwoZoneParams(1, 1, 1, 1, 1, 1, 60), SCENE.replace(length_unit="cm"), length_unit="dm")


def test_a_scene_grid_has_its_own_name_and_the_run_never_replaces_it(db, tmp_path):
    fitted = read_all_inputs(db)[0].scheme_id
    scene = tmp_path / "fine.toml"
    scene.write_text('name = "fine"\nx_count = 70\nz_count = 60\n')
    mine = write_scheme_grid(db, fitted, tmp_path / "grids", scene_file=scene)
    assert mine.path == grid_path(tmp_path, 55, 0.4, "fine")
    assert mine.path == tmp_path / "grids" / "scene-fine" / "drawlab_grid_dip55_width0.40m.nc"
    before = os.stat(mine.path)
    run_grid = write_scheme_grid(db, fitted, tmp_path / "grids")  # what `drawlab run` writes
    assert run_grid.status == "written" and run_grid.path == grid_path(tmp_path, 55, 0.4) != mine.path
    after = os.stat(mine.path)
    assert (after.st_mtime_ns, after.st_ino) == (before.st_mtime_ns, before.st_ino)
    with xr.open_dataset(mine.path) as ds:
        assert (ds.sizes["x"], ds.sizes["z"]) == (70, 60)
    unnamed = tmp_path / "unnamed.toml"
    unnamed.write_text("x_count = 71\n")
    other = write_scheme_grid(db, fitted, tmp_path / "grids", scene_file=unnamed)
    with xr.open_dataset(other.path) as ds:  # named by a hash of what was asked, the same for every scheme
        assert other.path.parent.name == f"scene-{scene_name(unnamed)}" and ds.sizes["x"] == 71
    assert scene_name(unnamed) != scene_name(None, {"x_count": 71}) != scene_name(None, {"x_count": 72})
    overridden = write_scheme_grid(db, fitted, tmp_path / "grids", scene_overrides={"z_count": 33})
    assert overridden.path.parent.name == f"scene-{scene_name(None, {'z_count': 33})}"
    assert overridden.path not in (mine.path, other.path)
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "../up"\n')
    with pytest.raises(SceneError, match="bad.toml: name must be"):
        write_scheme_grid(db, fitted, tmp_path / "grids", scene_file=bad)


def test_write_grids_computes_in_worker_threads_writes_in_the_caller_and_a_failure_stops_no_other(
        db, tmp_path, monkeypatch):
    import threading

    import pipeline.store.grids as gridstore

    first, second = (i.scheme_id for i in read_all_inputs(db))
    computed_in, written_in = [], []
    real_inputs = gridstore.read_scheme_inputs
    real_dataset, real_write = gridstore.scheme_dataset, gridstore.write_grid

    def inputs_of(bind, scheme_id):  # the second scheme as fitted as the first (its own label and file)
        if scheme_id == second:
            return dataclasses.replace(real_inputs(bind, first), scheme_id=second, dip_deg=40.0, ore_width_m=0.3)
        return real_inputs(bind, scheme_id)

    def dataset(inputs, scene, counters=None):
        computed_in.append(threading.current_thread().name)
        if inputs.scheme_id == first:
            raise RuntimeError("injected: this grid broke")
        return real_dataset(inputs, scene, counters)

    def write(ds, path):
        written_in.append(threading.current_thread().name)
        return real_write(ds, path)

    monkeypatch.setattr(gridstore, "read_scheme_inputs", inputs_of)
    monkeypatch.setattr(gridstore, "scheme_dataset", dataset)
    monkeypatch.setattr(gridstore, "write_grid", write)
    outcomes = list(gridstore.write_grids(db, [first, second], tmp_path / "grids", workers=2))
    assert [(o.label, o.status) for o in outcomes] == [("D55-W40", "failed"), ("D40-W30", "written")]
    assert outcomes[0].reason == "RuntimeError: injected: this grid broke" and not outcomes[0].path.exists()
    assert outcomes[1].path.is_file()
    assert len(computed_in) == 2 and all(name.startswith("drawlab-grid") for name in computed_in)
    assert written_in == [threading.current_thread().name]  # the one writer: the caller

    again = list(gridstore.write_grids(db, [first, second], tmp_path / "grids"))
    assert [o.status for o in again] == ["failed", "unchanged"] and len(computed_in) == 3
