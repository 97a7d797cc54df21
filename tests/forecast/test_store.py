"""``drawlab forecast`` end to end on a real database: views, replacement, netCDF, errors."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from sqlalchemy import delete, select, text
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from models import Scheme
from models.analysis import FitResult as FitRow
from pipeline.cli import app
from pipeline.model.fits.result import Z95
from pipeline.model.forecast.defaults import default_geometry
from pipeline.model.forecast.scheme import ForecastInputs, compute
from pipeline.model.theory import TwoZoneParams
from pipeline.store.forecasts import (
    forecast_dataset,
    forecast_path,
    log_covariance,
    read_forecast_inputs,
    write_forecast_file,
)
from pipeline.store.ingest import ingest_paths
from tests.labfiles import write_test_folder

DRAWLAB_EXE = Path(sys.executable).parent / "drawlab"
PAPER = dict(alpha=1.427, beta=0.663, alpha1=0.420, beta1=1.027, f=3.40)
SE = dict(alpha=0.01, beta=0.005, alpha1=0.15, beta1=0.17, f=0.05)
CURVE_COLUMNS = ["dip_deg", "ore_width_m", "scheme", "geometry", "geometry_sha256", "drawn", "drawn_mass_kg",
                 "length_unit", "recovery", "dilution", "waste_fraction", "iez_area", "recovery_p05", "recovery_p95",
                 "dilution_p05", "dilution_p95"]
SUMMARY_COLUMNS = ["dip_deg", "ore_width_m", "scheme", "geometry", "geometry_sha256", "length_unit",
                   "dilution_entry_drawn", "stop_drawn", "recovery_at_stop", "dilution_at_stop",
                   "drawn_grade_at_stop", "metal_recovery_at_stop", "status", "message", "warnings"]


def quiet(_):
    pass


def add_fitted_scheme(engine, tmp_path, status="ok"):
    """One stored test of scheme D55-W40 and a default pooled fit with the paper's parameters (dm)."""
    write_test_folder(tmp_path / "in", test_id="D55-W40-R1")
    ingest_paths(engine, [tmp_path / "in"], echo=quiet, echo_err=quiet)
    with Session(engine) as session:
        scheme_id = session.execute(select(Scheme.id).where(Scheme.label == "D55-W40")).scalar_one()
        values = {}
        for k, v in PAPER.items():
            s = SE[k] / v
            values.update({k: v, f"{k}_se": SE[k], f"{k}_ci_low": v * math.exp(-Z95 * s),
                           f"{k}_ci_high": v * math.exp(Z95 * s)})
        session.add(FitRow(scheme_id=scheme_id, method="robust", is_default=True, length_unit="dm", status=status,
                           message="", n_tests=1, n_markers=12, n_drawn=8, z_l=2.5, z_l_source="given",
                           n_evaluations=1, seconds=0.0, inputs_sha256="0" * 64, code_version="test", **values))
        session.commit()


def run(*args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


def run_exe(*args):
    """The installed ``drawlab`` in a process of its own: what a user sees, error boundary included."""
    done = subprocess.run([str(DRAWLAB_EXE), *map(str, args)], capture_output=True, text=True, timeout=300,
                          env={k: v for k, v in os.environ.items() if k != "DRAWLAB_DB"})
    return done.returncode, done.stdout, done.stderr


def test_forecast_stores_the_views_replaces_its_rows_and_writes_netcdf(engine, db_url, tmp_path):
    add_fitted_scheme(engine, tmp_path)
    out = tmp_path / "out"
    code, stdout, stderr = run("forecast", "--scheme", "D55-W40", "--db", db_url, "--out", out, "--draws", 40,
                               "--samples", 10)
    assert code == 0, stderr
    assert "dilution entry" in stdout and "status ok" in stdout
    with engine.connect() as c:
        curve = c.execute(text("SELECT * FROM forecast_curve ORDER BY drawn"))
        assert list(curve.keys()) == CURVE_COLUMNS
        rows = [r._asdict() for r in curve]
        summary = c.execute(text("SELECT * FROM forecast_summary"))
        assert list(summary.keys()) == SUMMARY_COLUMNS
        (s,) = [r._asdict() for r in summary]
    assert len(rows) == 40 and {r["geometry"] for r in rows} == {"default"} and rows[0]["length_unit"] == "dm"
    kg_per_dm2 = 1841.0 * 0.300 * 0.1 ** 2  # the test's density x thickness x (m per dm)**2
    assert rows[5]["drawn_mass_kg"] == pytest.approx(rows[5]["drawn"] * kg_per_dm2)
    assert all(r["recovery_p05"] <= r["recovery"] + 0.02 and r["recovery"] <= r["recovery_p95"] + 0.02 for r in rows)
    assert s["scheme"] == "D55-W40" and s["status"] == "ok" and s["geometry_sha256"] == default_geometry(55, 0.4).sha256
    assert s["dilution_entry_drawn"] == pytest.approx(3.294, rel=1e-3)  # tests/forecast/test_areas: brute force
    assert (out / "forecast" / "drawlab_forecast_D55-W40_default.nc").is_file()

    # the same scheme and geometry again: its rows replaced; another geometry: added
    assert run("forecast", "--scheme", "D55-W40", "--db", db_url, "--out", out, "--draws", 30, "--samples", 0)[0] == 0
    ore = tmp_path / "lens.toml"
    ore.write_text('length_unit = "cm"\nore = [[-10, 30], [20, 25], [40, 50], [0, 60], [-10, 30]]\n'
                   "ore_grade = 1.5\nwaste_grade = 0.1\ncutoff = 0.3\n")
    assert run("forecast", "--scheme", "D55-W40", "--db", db_url, "--out", out, "--geometry", ore, "--draws", 30,
               "--samples", 0)[0] == 0
    with engine.connect() as c:
        counts = dict(c.execute(text("SELECT geometry, COUNT(*) FROM forecast_curve GROUP BY geometry")).all())
        lens = c.execute(text("SELECT * FROM forecast_summary WHERE geometry = 'lens'")).one()._asdict()
        default = c.execute(text("SELECT recovery_p05 FROM forecast_curve WHERE geometry = 'default'")).all()
    assert counts == {"default": 30, "lens": 30}
    assert all(r[0] is None for r in default)  # no samples: no bands, NULL not NaN
    assert lens["dilution_entry_drawn"] == 0.0  # waste at the drawpoint
    assert lens["drawn_grade_at_stop"] is not None and lens["metal_recovery_at_stop"] is not None

    # a refit replaces the fit row: its forecasts go with it
    with Session(engine) as session:
        session.execute(delete(FitRow))
        session.commit()
    with engine.connect() as c:
        assert c.execute(text("SELECT COUNT(*) FROM forecast_point")).scalar() == 0
        assert c.execute(text("SELECT COUNT(*) FROM forecast_summary")).scalar() == 0


def test_netcdf_round_trip(tmp_path):
    params = TwoZoneParams(**PAPER, z_l=2.5, dip_deg=55.0)
    inputs = ForecastInputs(1, "D55-W40", 55.0, 0.4, 1, "robust", "ok", "dm", params,
                            np.diag([0.01, 0.01, 0.1, 0.1, 0.02]) ** 2, 5.523)
    geometry = default_geometry(55.0, 0.4)
    ds = forecast_dataset(inputs, geometry, compute(inputs, geometry, draws=25, samples=8, seed=1))
    path = write_forecast_file(ds, forecast_path(tmp_path, "D55-W40", "default"))
    with xr.open_dataset(path) as back:
        xr.testing.assert_identical(back.load(), ds)
    assert ds.attrs["Conventions"] == "CF-1.8" and ds["drawn"].attrs["units"] == "dm2"
    assert not list(path.parent.glob(".*.tmp"))


def test_covariance_from_the_stored_intervals(sqlite_engine, tmp_path):
    add_fitted_scheme(sqlite_engine, tmp_path)
    with Session(sqlite_engine) as session:
        inputs = read_forecast_inputs(session, "D55-W40")
        fit = session.execute(select(FitRow)).scalar_one()
        cov = log_covariance(fit)
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), [SE[k] / PAPER[k] for k in PAPER], rtol=1e-9)
    assert np.count_nonzero(cov - np.diag(np.diag(cov))) == 0
    assert inputs.params.alpha == PAPER["alpha"] and inputs.length_unit == "dm"


@pytest.mark.parametrize("geometry_text, expected", [
    ('length_unit = "cm"\nore = [[0, 0], [10, 0], [10, 10]]\n', "ore: polygon is open"),
    ('length_unit = "ft"\nore = [[0, 0], [10, 0], [10, 10], [0, 0]]\n', "length_unit: unknown unit 'ft'"),
    ('length_unit = "cm"\nore = [[0, 0], [10, 0], [10, 10], [0, 0]]\ncolor = 1\n', "color: unknown key"),
    ('name = "' + "x" * 101 + '"\nlength_unit = "cm"\nore = [[0, 0], [10, 0], [10, 10], [0, 0]]\n',
     "name: at most 100 characters"),  # the stored name's column: PostgreSQL would refuse it after the work
])
def test_a_bad_geometry_is_one_line_naming_file_and_key(sqlite_engine, tmp_path, geometry_text, expected):
    add_fitted_scheme(sqlite_engine, tmp_path)
    url = str(sqlite_engine.url)
    bad = tmp_path / "bad.toml"
    bad.write_text(geometry_text)
    code, stdout, stderr = run_exe("forecast", "--scheme", "D55-W40", "--db", url, "--geometry", bad, "--samples", 0)
    assert code == 2 and stderr.startswith(f"error: {bad}: {expected}") and stderr.count("\n") == 1, stderr
    with sqlite_engine.connect() as c:
        assert c.execute(text("SELECT COUNT(*) FROM forecast_result")).scalar() == 0


def test_unknown_scheme_and_a_scheme_without_fit_are_refused(sqlite_engine, tmp_path):
    url = str(sqlite_engine.url)
    code, _, stderr = run_exe("forecast", "--scheme", "D55-W40", "--db", url)
    assert code == 2 and "no scheme D55-W40" in stderr
    write_test_folder(tmp_path / "in", test_id="D50-W40-R1", dip_deg=50.0)
    ingest_paths(sqlite_engine, [tmp_path / "in"], echo=quiet, echo_err=quiet)
    code, _, stderr = run_exe("forecast", "--scheme", "D50-W40", "--db", url)
    assert code == 2 and "has no default fit" in stderr and stderr.count("\n") == 1
    code, _, stderr = run_exe("forecast", "--scheme", "55/40", "--db", url)
    assert code == 2 and "not a scheme label" in stderr
    for seed in (-1, 2**31):  # numpy refuses the first, PostgreSQL's integer column the second
        code, _, stderr = run_exe("forecast", "--scheme", "D50-W40", "--db", url, "--seed", seed)
        assert code == 2 and "--seed must be between 0 and" in stderr and stderr.count("\n") == 1, stderr


def test_the_recomputed_information_reproduces_the_fits_own_standard_errors(tmp_path):
    """A robust fit with z_L given: the observed information recomputed from the markers at the
    stored estimates gives back the standard errors the fit stored (its intervals)."""
    from pipeline.model.synthetic import table1_schemes
    from pipeline.store.db import make_engine
    from pipeline.store.forecasts import fit_correlation, observed_log_covariance
    from tests.labfiles import analysed_database

    path = analysed_database(tmp_path, [table1_schemes()[0]])
    engine = make_engine(f"sqlite:///{path}")
    try:
        with Session(engine) as session:
            fit = session.execute(select(FitRow).where(FitRow.is_default.is_(True), FitRow.test_pk.is_(None))).scalar_one()
            assert fit.method == "robust" and fit.z_l_source == "given"
            cov = observed_log_covariance(session, fit.scheme_id, fit)
            corr = fit_correlation(session, fit.scheme_id, fit)
            inputs = read_forecast_inputs(session, "D55-W40")
    finally:
        engine.dispose()
    stored = np.sqrt(np.diag(log_covariance(fit)))
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), stored, rtol=1e-6)
    np.testing.assert_allclose(np.diag(corr), 1.0)
    assert corr[2, 3] < -0.5  # alpha1 and beta1 trade off: the reason for the correlations
    np.testing.assert_allclose(inputs.log_cov, cov, rtol=1e-6, atol=1e-12)
    assert "correlations of the observed information" in inputs.covariance_note
