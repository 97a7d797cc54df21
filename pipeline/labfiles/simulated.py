"""Simulated tests written as lab folders (docs/format.md), byte for byte reproducible.

``simulate_batch`` simulates every repetition of a list of schemes with
``pipeline.model.synthetic`` and writes each as a test folder (test.toml, markers.csv,
draws.csv) with fixed formatting, plus ``TRUTH.csv`` with the parameters behind them.
``sample_data/README.md`` states the assumptions behind the bundled batch.
"""

from __future__ import annotations

import csv
import io
from datetime import date, timedelta
from pathlib import Path

import numpy as np

from pipeline.model.synthetic import Layout, SchemeSpec, SimulatedTest, simulate_test


def toml_value(value) -> str:
    """A test.toml value as TOML writes it (strings quoted and escaped, dates bare)."""
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (date, int)):
        return str(value)
    return repr(float(value))


def render_files(test: SimulatedTest) -> dict[str, str]:
    """The three files of a test folder, as text with fixed formatting."""
    toml = "".join(f"{key} = {toml_value(value)}\n" for key, value in test.meta.items())
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["marker_id", "x0", "z0", "step"])
    for mid, x, z, s in zip(test.marker_id, test.x0_mm, test.z0_mm, test.step):
        writer.writerow([mid, f"{x:.1f}", f"{z:.1f}", str(int(s)) if s else ""])
    markers = out.getvalue()
    draws = "step,mass\n" + "".join(f"{i},{m:.3f}\n" for i, m in enumerate(test.mass_kg, start=1))
    return {"test.toml": toml, "markers.csv": markers, "draws.csv": draws}


def write_test(folder: Path, test: SimulatedTest) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in render_files(test).items():
        (folder / name).write_text(text, encoding="utf-8", newline="")
    return folder


class ExistingTestFolder(FileExistsError):
    """A test folder the batch would write already exists (and overwriting was not asked)."""


def simulate_batch(out: Path, schemes: list[SchemeSpec], repetitions: int = 3, seed: int = 2018,
                   layout: Layout = Layout(), overwrite: bool = False) -> list[Path]:
    """Write ``repetitions`` tests of every scheme under ``out`` plus ``TRUTH.csv``.

    Each test draws from its own stream ``default_rng([seed, scheme index, repetition])``,
    so adding schemes or repetitions leaves the others unchanged. Raises
    ``ExistingTestFolder`` before writing anything when one of the test folders exists,
    unless ``overwrite``.
    """
    tests = []
    for i, spec in enumerate(schemes):
        for rep in range(1, repetitions + 1):
            rng = np.random.default_rng([seed, i, rep])
            tests.append(simulate_test(spec, rep, layout, rng, date(2018, 5, 14) + timedelta(days=3 * len(tests))))
    if not overwrite:
        for test in tests:
            if (out / test.meta["test_id"]).exists():
                raise ExistingTestFolder(f"test folder {out / test.meta['test_id']} already exists; nothing was "
                                         "written (give --overwrite to replace it, or choose another folder)")
    out.mkdir(parents=True, exist_ok=True)
    folders = [write_test(out / test.meta["test_id"], test) for test in tests]
    truth = "dip_deg,ore_width_mm,param_unit,alpha,beta,alpha1,beta1,f,z_l\n" + "".join(
        f"{s.dip_deg:g},{s.ore_width_mm:g},{s.param_unit},{s.params.alpha!r},{s.params.beta!r},"
        f"{s.params.alpha1!r},{s.params.beta1!r},{s.params.f!r},{s.params.z_l!r}\n"
        for s in schemes
    )
    (out / "TRUTH.csv").write_text(truth, encoding="utf-8", newline="")
    return folders
