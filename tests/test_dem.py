"""`drawlab simulate --engine dem`: a quick DEM twin (a few hundred grains on LAMMPS) end to
end: simulate, ingest, run; valid lab files; the same seed gives the same bytes; mistakes
are one line and exit 2; a missing LAMMPS names the extra; Ctrl-C leaves no half folder.
Nothing here is timed (``drawlab bench --case dem`` measures)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pipeline.labfiles import dem, dem_folders
from pipeline.labfiles.reader import read_test_folder

DRAWLAB = str(Path(sys.executable).with_name("drawlab"))
FILES = ("test.toml", "markers.csv", "draws.csv", dem_folders.RAW_FILE)
QUICK = ["--engine", "dem", "--quick", "--seed", "7"]


def drawlab(*args: str, cwd: Path, python: str | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "DRAWLAB_DB"}
    command = [sys.executable, "-c", python, *args] if python else [DRAWLAB, *args]
    return subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def one_line_error(done: subprocess.CompletedProcess, *words: str) -> str:
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def batch(tmp_path_factory) -> Path:
    """Two quick DEM tests (seeds 7 and 8) with the heap test, written by the command line."""
    root = tmp_path_factory.mktemp("dem")
    done = drawlab("simulate", str(root / "lab"), *QUICK, "--repetitions", "2", cwd=root)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "wrote 2 DEM tests" in done.stdout and "heap test" in done.stdout
    assert "drawing" in done.stderr and "grains out" in done.stderr  # progress
    return root / "lab"


def test_the_folders_are_valid_lab_tests_with_their_raw_result(batch):
    folders = sorted(p for p in batch.iterdir())
    assert [p.name for p in folders] == [f.name for f in folders if not f.name.startswith(".")]
    assert len(folders) == 2 and all(p.name.endswith(f"-DEM-R{i}") for i, p in enumerate(folders, 1))
    for rep, folder in enumerate(folders, start=1):
        assert sorted(p.name for p in folder.iterdir()) == sorted(FILES)
        record = read_test_folder(folder)  # the reader drawlab ingest uses: valid or RecordError
        meta = tomllib.loads((folder / "test.toml").read_text())
        assert meta["operator"] == "drawlab simulate --engine dem" and meta["repetition"] == rep
        assert "LAMMPS 2025" in meta["notes"] and f"seed={6 + rep}" in meta["notes"]
        assert "heap test of the same grains" in meta["notes"] and "material.friction=0.5" in meta["notes"]
        assert 10 < meta["repose_angle_deg"] < meta["dip_deg"] == 55.0
        assert meta["drawpoint_width"] == 40.0 and meta["model_x_min"] < 0 < meta["model_x_max"]
        assert meta["model_height"] > 50.0 and meta["footwall_x0"] == 20.0 and "hanging_wall_x0" not in meta
        assert record.footwall_x0_m == pytest.approx(0.020) and record.hanging_wall_x0_m is None
        assert record.n_markers >= 15 and 0 < record.n_drawn < record.n_markers
        steps = [s for s in record.marker_steps if s is not None]
        assert min(steps) >= 1 and max(steps) <= record.n_steps
        assert np.all(np.asarray(record.z0_m) > 0)

        # each drawn marker's step is the step its grain came out in (25 grains a step)
        raw = dem_folders.read_raw(folder)
        assert raw.attrs["Conventions"].startswith("CF") and raw.attrs["seed"] == 6 + rep
        assert raw["x0"].attrs["units"] == "mm" and raw["exit_time"].attrs["units"] == "s"
        rank = {int(g): k for k, g in enumerate(raw["exit_grain_id"].values)}
        assert len(rank) == raw.sizes["exit"] and set(rank) <= set(raw["grain_id"].values.tolist())
        n_steps = record.n_steps
        rows = (folder / "markers.csv").read_text().splitlines()[1:]
        for row in rows:
            _, x0, z0, step, grain = row.split(",")
            expected = min(rank[int(grain)] // 25 + 1, n_steps) if int(grain) in rank else None
            assert (int(step) if step else None) == expected, row
        # a step's mass: the bulk area of its grains times the thickness and the bulk density
        draws = np.loadtxt(folder / "draws.csv", delimiter=",", skiprows=1)
        diam = dict(zip(raw["grain_id"].values.tolist(), raw["diameter"].values / 1000.0))
        area = sum(math.pi / 4 * diam[int(g)] ** 2 for g in raw["exit_grain_id"].values)
        phi = raw.attrs["packing_fraction"]
        assert draws[:, 1].sum() == pytest.approx(area / phi * 0.3 * 1841.0, rel=1e-4)
        assert draws[:, 2].sum() == raw.sizes["exit"]


def test_the_same_seed_gives_the_same_files(batch, tmp_path):
    done = drawlab("simulate", str(tmp_path / "again"), *QUICK, "--repetitions", "1", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    first = sorted(batch.iterdir())[0]
    again = tmp_path / "again" / first.name
    for name in FILES:
        assert (again / name).read_bytes() == (first / name).read_bytes(), name


def test_ingest_and_run_treat_them_like_any_test(batch, tmp_path):
    db = str(tmp_path / "lab.db")
    done = drawlab("ingest", str(batch), "--db", db, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("stored D55-") == 2 and "0 refused" in done.stdout
    done = drawlab("run", "--data", str(batch), "--db", db, "--out", str(tmp_path / "out"), "--models", "two_zone",
                   cwd=tmp_path)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    assert "run 1 completed: 0 failed steps" in done.stdout
    report = (tmp_path / "out" / "report" / "report.md").read_text()
    assert "drawlab simulate --engine dem" in report and "DEM twin, LAMMPS 20250722" in report


def test_an_existing_folder_is_refused_before_anything_runs(batch, tmp_path):
    before = {p: (p / "test.toml").read_bytes() for p in batch.iterdir()}
    done = drawlab("simulate", str(batch), *QUICK, "--repetitions", "1", cwd=tmp_path)
    one_line_error(done, "already exists", "--overwrite", sorted(before)[0].name)
    assert {p: (p / "test.toml").read_bytes() for p in batch.iterdir()} == before


@pytest.mark.parametrize("args, words", [
    (["--dip", "95"], ["--dip: 95 is out of range"]),
    (["--draw-share", "0"], ["--draw-share"]),
    (["--length-unit", "inch"], ["--length-unit: 'inch' is not one of mm, cm, dm, m"]),
    (["--ore-width", "10"], ["--ore-width", "drawpoint"]),
    (["--height", "100", "--grains", "500"], ["--height and --grains"]),
    (["--sigma", "0.2"], ["--sigma is an option of --engine model"]),
    (["--repose-angle", "60"], ["--repose-angle: 60 must be below the dip"]),
    (["--walls", "glass"], ["--walls"]),
], ids=lambda v: v[0] if isinstance(v[0], str) else None)
def test_a_bad_option_is_one_line_and_exit_2(tmp_path, args, words):
    done = drawlab("simulate", str(tmp_path / "x"), "--engine", "dem", *args, cwd=tmp_path)
    one_line_error(done, *words)
    assert not (tmp_path / "x").exists()


def test_engine_and_model_options(tmp_path):
    one_line_error(drawlab("simulate", str(tmp_path / "x"), "--engine", "pfc", cwd=tmp_path),
                   "--engine: 'pfc' is not one of model, dem")
    one_line_error(drawlab("simulate", str(tmp_path / "x"), "--dip", "50", cwd=tmp_path),
                   "--dip is an option of --engine dem")
    one_line_error(drawlab("simulate", str(tmp_path / "x"), "--engine", "dem", "--repose", cwd=tmp_path),
                   "--repose", "leave OUT out")
    assert not (tmp_path / "x").exists()


def test_without_lammps_the_error_names_the_extra(tmp_path):
    python = ("import sys; sys.modules['lammps'] = None; sys.argv[0] = 'drawlab';"
              " from pipeline.cli import entry; entry()")
    done = drawlab("simulate", str(tmp_path / "x"), "--engine", "dem", "--quick", cwd=tmp_path, python=python)
    one_line_error(done, "'dem' extra", 'pip install -e ".[dem]"')
    assert not (tmp_path / "x").exists()
    done = drawlab("simulate", "--engine", "dem", "--repose", cwd=tmp_path, python=python)
    one_line_error(done, 'pip install -e ".[dem]"')


# --- writing folders, without LAMMPS -------------------------------------------------------


def fake_result(seed: int = 1, drawn: int = 60) -> dem.DrawResult:
    """A DrawResult as simulate_draw returns it, on a lattice (no physics)."""
    s = dem.draw_settings(n_grains=300, seed=seed)
    rng = np.random.default_rng(seed)
    segs = dem.container(s, s.fill_height + 2)
    xs, ys = np.meshgrid(np.arange(-s.left_extent + 1, 4.0, 1.0), np.arange(0.6, s.fill_height, 1.0))
    x, y = xs.ravel(), ys.ravel()
    ids = np.arange(1, x.size + 1, dtype=np.int64)
    order = ids[np.argsort(np.hypot(x, y))][:drawn]
    from dataclasses import asdict
    return dem.DrawResult(
        settings={**asdict(s), "dt": 1e-3}, lammps_version=20250722, ids=ids, diameter=rng.uniform(0.8, 1.2, x.size),
        x0=x, y0=y, exit_id=order, exit_step=np.arange(drawn, dtype=np.int64) * 10,
        exit_time=np.arange(drawn) * 0.01, wall_segments=np.array([seg for _, seg in segs]),
        wall_names=[n for n, _ in segs], wall_grains=np.zeros((0, 3)), dt=1e-3, contact_time=0.027,
        max_overlap_settled=0.01, mean_overlap_settled=0.002, max_overlap_draw=0.01, packing_fraction=0.82,
        stop_reason="target", settled=True, timings=dict(settle=0.0, draw=0.0, python=0.0, total=0.0),
        steps=dict(settle=0, draw=0))


def test_ctrl_c_while_writing_leaves_no_half_folder(tmp_path, monkeypatch):
    m = dem_folders.LabMapping(level_spacing=25.0, repose_angle_deg=23.0)
    result = fake_result()

    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(dem_folders, "write_raw", interrupted)
    with pytest.raises(KeyboardInterrupt):
        dem_folders.write_test(tmp_path, result, m, 1)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    folder = dem_folders.write_test(tmp_path, result, m, 1)
    assert sorted(p.name for p in folder.iterdir()) == sorted(FILES)
    read_test_folder(folder)
    old = (folder / "markers.csv").read_bytes()
    monkeypatch.setattr(dem_folders, "write_raw", interrupted)
    with pytest.raises(KeyboardInterrupt):  # an overwrite stopped half-way keeps the old folder whole
        dem_folders.write_test(tmp_path, fake_result(drawn=90), m, 1, overwrite=True)
    assert [p.name for p in tmp_path.iterdir()] == [folder.name]
    assert (folder / "markers.csv").read_bytes() == old and (folder / dem_folders.RAW_FILE).is_file()


def test_ctrl_c_during_a_simulation_stops_cleanly(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from pipeline.cli import app

    calls = []

    def simulate_draw(s, progress=None):
        calls.append(s.seed)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return replace(fake_result(s.seed), settings={**fake_result(s.seed).settings, "seed": s.seed})

    monkeypatch.setattr(dem, "simulate_draw", simulate_draw)
    monkeypatch.setattr(dem, "lammps_version", lambda: 20250722)
    out = tmp_path / "lab"
    result = CliRunner().invoke(app, ["simulate", str(out), "--engine", "dem", "--grains", "300",
                                      "--repose-angle", "23", "--repetitions", "3", "--level-spacing", "25"])
    assert result.exit_code == 130, result.output
    assert "stopped (Ctrl-C): 1 of 3 tests written" in result.output
    assert [p.name for p in out.iterdir()] == [next(out.iterdir()).name]  # one folder, no hidden leftovers
    assert calls == [2018, 2019]


def test_wall_keys_and_a_hanging_wall():
    s = dem.draw_settings(n_grains=300, ore_width=12.0, seed=1)
    assert s.ore_width == 12.0 and s.fill_height == pytest.approx(300 * dem.mean_grain_area(s.material) / 0.82 / 12,
                                                                  abs=0.01)
    result = replace(fake_result(), settings={**fake_result().settings, "ore_width": 12.0,
                                              "fill_height": s.fill_height})
    m = dem_folders.LabMapping(length_unit="cm", grain_size=0.5, level_spacing=2.5, marker_spacing=1.5,
                               model_thickness=30.0, repose_angle_deg=23.0)
    meta = dem_folders.test_meta(result, m, 1)
    assert meta["footwall_x0"] == 2.0 and meta["hanging_wall_x0"] == 2.0 - 6.0 == meta["model_x_min"]
    assert meta["ore_width"] == 6.0 and meta["test_id"] == "D55-W6-DEM-R1" and meta["length_unit"] == "cm"
    without = dem_folders.test_meta(fake_result(), m, 1)  # no hanging wall: the footwall only
    assert without["footwall_x0"] == 2.0 and "hanging_wall_x0" not in without
    assert m.digits == 2


def test_the_report_names_each_tests_source():
    from pipeline.publish.report.data import test_source

    notes = "DEM twin: drawlab simulate --engine dem on LAMMPS 20250722 (GRANULAR), 2-D discs; ..."
    assert test_source("drawlab simulate --engine dem", notes) == "DEM twin, LAMMPS 20250722"
    assert test_source("drawlab simulate", "synthetic: sigma=0.12") == "flow law simulation"
    assert test_source("A. Tester", None) == test_source(None, None) == "lab"
