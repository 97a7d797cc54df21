import csv
import filecmp
import subprocess
import sys
from pathlib import Path

import numpy as np

from pipeline.labfiles.simulated import simulate_batch
from pipeline.model.synthetic import Layout, SchemeSpec, simulate_test, table1_schemes
from pipeline.model.theory import TwoZoneParams

ROOT = Path(__file__).resolve().parents[1]
DRAWLAB = str(Path(sys.executable).with_name("drawlab"))


def test_sample_data_regenerates_byte_for_byte(tmp_path):
    """sample_data/README.md promises this command reproduces the bundled batch."""
    subprocess.run([DRAWLAB, "simulate", str(tmp_path)], check=True, capture_output=True)
    cmp = filecmp.dircmp(ROOT / "sample_data", tmp_path, ignore=["README.md"])
    assert not cmp.left_only and not cmp.right_only, (cmp.left_only, cmp.right_only)
    assert len(cmp.common_dirs) == 18
    for sub in cmp.common_dirs:
        _, mismatch, errors = filecmp.cmpfiles(ROOT / "sample_data" / sub, tmp_path / sub,
                                               ["test.toml", "markers.csv", "draws.csv"], shallow=False)
        assert not mismatch and not errors, (sub, mismatch, errors)
    assert (ROOT / "sample_data" / "TRUTH.csv").read_bytes() == (tmp_path / "TRUTH.csv").read_bytes()


def test_without_scatter_each_marker_is_drawn_in_the_step_holding_its_discharge():
    spec = table1_schemes()[0]
    layout = Layout(sigma=0.0)
    t = simulate_test(spec, 1, layout, np.random.default_rng(0))
    cum = np.concatenate([[0.0], np.cumsum(t.mass_kg)])
    mass = np.exp(t.true_ln_mass_kg)
    drawn = t.step > 0
    assert drawn.any() and (~drawn).any()
    k = t.step[drawn]
    assert np.all(cum[k - 1] < mass[drawn]) and np.all(mass[drawn] <= cum[k])
    assert np.all(mass[~drawn] > cum[-1])  # markers beyond the final draw stay undrawn


def test_scatter_is_log_normal_with_the_asked_sigma():
    spec = table1_schemes()[0]
    t = simulate_test(spec, 1, Layout(sigma=0.3), np.random.default_rng(5))
    residual = t.observed_ln_mass_kg - t.true_ln_mass_kg
    assert abs(np.mean(residual)) < 0.04 and abs(np.std(residual) - 0.3) < 0.03  # n = 732


def test_batch_layout_and_files(tmp_path):
    spec = SchemeSpec(50.0, 300.0, TwoZoneParams(1.2, 0.8, 0.4, 1.0, 3.0, 2.0, 50.0))
    folders = simulate_batch(tmp_path, [spec], repetitions=2, seed=1)
    assert [f.name for f in folders] == ["D50-W30-R1", "D50-W30-R2"]
    with open(folders[0] / "markers.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    levels = sorted({float(r["z0"]) for r in rows})
    assert levels == [50.0 * i for i in range(1, 13)]
    xs = sorted(float(r["x0"]) for r in rows if float(r["z0"]) == 50.0)
    assert np.allclose(np.diff(xs), 15.0)
    assert (folders[0] / "markers.csv").read_text() != (folders[1] / "markers.csv").read_text()


def test_simulate_refuses_an_existing_test_folder_and_writes_nothing(tmp_path):
    batch = tmp_path / "lab"
    cmd = [DRAWLAB, "simulate", str(batch), "--repetitions", "1"]
    subprocess.run(cmd, check=True, capture_output=True)
    real = batch / "D55-W40-R1" / "draws.csv"
    real.write_text("step,mass\n1,2.5\n")  # the lab's own file
    (batch / "TRUTH.csv").unlink()
    again = subprocess.run(cmd, capture_output=True, text=True)
    assert again.returncode == 2
    lines = again.stderr.strip().splitlines()
    assert len(lines) == 1 and str(batch / "D55-W40-R1") in lines[0] and "--overwrite" in lines[0], again.stderr
    assert "Traceback" not in again.stderr
    assert real.read_text() == "step,mass\n1,2.5\n" and not (batch / "TRUTH.csv").exists()  # nothing written
    forced = subprocess.run([*cmd, "--overwrite"], capture_output=True, text=True)
    assert forced.returncode == 0, forced.stderr
    assert real.read_text() != "step,mass\n1,2.5\n" and (batch / "TRUTH.csv").is_file()


def test_simulate_help_shows_the_step_mass_unit():
    done = subprocess.run([DRAWLAB, "simulate", "--help"], capture_output=True, text=True,
                          env={**__import__("os").environ, "COLUMNS": "200", "TERM": "dumb"})
    assert done.returncode == 0 and "draw step [kg]" in done.stdout, done.stdout
