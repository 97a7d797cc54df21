"""drawlab bench runs and reports: rows with the documented fields, each error figure naming
its reference, the independent references themselves (no timings asserted)."""

import json

import numpy as np
import pytest

from pipeline.bench.discharge import REF_50_DIGITS, REF_NUMERICAL, numerical_reference
from pipeline.bench.main import check_accuracy, main
from pipeline.bench.outline import REF_BISECTION, REF_DIRECT, bisect_boundary
from pipeline.bench.scaling import REF_PLAIN, grid_rows, plain_broadcast_log_discharge
from pipeline.model.synthetic import table1_schemes
from pipeline.model.theory import TwoZoneParams, iez_outline, log_apex_discharge, log_discharge
from tests.theory.mp_reference import ln_q0_mp

P_55_40 = table1_schemes()[0].params  # dm


def _rows(rows, **match):
    found = [r for r in rows if all(r.get(k) == v for k, v in match.items())]
    assert found, f"no row with {match}"
    return found


def test_quick_discharge_and_outline_rows_name_their_independent_references(tmp_path):
    out = tmp_path / "bench"
    assert main(quick=True, json_path=tmp_path / "rows.json", out=out, cases=("discharge", "outline")) == 0
    rows = json.loads((tmp_path / "rows.json").read_text())
    fields = {"case", "method", "tolerance", "n_points", "seconds", "seconds_per_point", "max_rel_error"}
    assert rows and all(fields <= set(r) for r in rows)
    # every error figure says what it was measured against
    assert all(r.get("reference") for r in rows if r["max_rel_error"] is not None)

    closed = _rows(rows, case="discharge", method="closed_form")[0]
    assert closed["reference"] == REF_NUMERICAL == "numerical route (solve_ivp, rtol 1e-12)"
    assert closed["n_points"] >= 100_000 and closed["n_error_points"] >= 5
    assert 0.0 < closed["max_rel_error"] <= 1e-10  # the numerical route is never bit-equal
    floating = _rows(rows, case="discharge", method="closed_form_float64")[0]
    assert floating["reference"] == REF_50_DIGITS == "closed form at 50 digits (float error only)"
    assert floating["max_rel_error"] <= 1e-13
    # the numerical route's convergence: each rtol against the tightest, the tightest against a tighter run
    numerical = {r["tolerance"]: r for r in _rows(rows, case="discharge", method="reference")}
    assert set(numerical) == {1e-6, 1e-9, 1e-12}
    assert numerical[1e-6]["reference"] == numerical[1e-9]["reference"] == REF_NUMERICAL
    assert numerical[1e-12]["reference"] == numerical_reference(1e-13)
    assert numerical[1e-6]["max_rel_error"] > numerical[1e-9]["max_rel_error"] > numerical[1e-12]["max_rel_error"]

    direct = _rows(rows, case="outline", method="direct")
    assert {r["reference"] for r in direct} == {REF_BISECTION} and REF_BISECTION == "bisection on the numerical route"
    assert {r["height_dm"] for r in direct} == {2.0, 5.5}  # apex in zone A and in zone B
    assert all(0.0 <= r["max_rel_error"] <= 1e-10 and r["n_error_points"] >= 2 for r in direct)
    assert all(r["tolerance"] is None for r in direct)  # no stopping rule dressed up as an error
    assert _rows(rows, case="outline", method="bisection")
    contour = _rows(rows, case="outline", method="contour")
    assert {r["reference"] for r in contour} == {REF_DIRECT}
    assert (out / "bench_discharge.png").stat().st_size > 0 and (out / "bench_outline.png").stat().st_size > 0


def test_grid_rows_compare_the_grid_path_with_the_plain_broadcast_formula():
    rows = grid_rows((50, 120), repeats=1)
    assert [r["n_points"] for r in rows] == [2500, 14400]
    for r in rows:
        assert r["reference"] == REF_PLAIN == "plain broadcast formula"
        assert r["n_error_points"] > 0.9 * r["n_points"]
        assert 0.0 <= r["max_rel_error"] <= 1e-10
        assert r["points_per_s"] > 0 and r["points_per_s_plain"] > 0


@pytest.mark.parametrize("dip", [45.0, 55.0, 90.0])
def test_plain_broadcast_formula_matches_the_50_digit_closed_form_in_both_zones(dip):
    p = TwoZoneParams(1.427, 0.663, 0.420, 1.027, 3.40, 2.5, dip)
    x, z = np.linspace(-2.0, 4.0, 7), np.array([0.3, 1.2, 2.5, 2.6, 4.0, 6.0])
    got = plain_broadcast_log_discharge(x, z, p)
    assert got.shape == (z.size, x.size)
    want = np.array([[ln_q0_mp(float(xi), float(zi), p) for xi in x] for zi in z])
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-12)


def test_bisection_finds_the_boundary_from_a_wrong_guess():
    height, z = 5.5, 4.0  # zone B level, apex in zone B
    _, right = iez_outline(height, z, P_55_40)
    half = float(right) - (z - P_55_40.z_l) * P_55_40.cot_dip
    ln_qf = float(log_apex_discharge(height, P_55_40))
    found = bisect_boundary(float(right) + 0.3 * half, z, ln_qf, +1, P_55_40, scale=half)
    assert found == pytest.approx(float(right), abs=1e-10 * half)
    assert float(log_discharge(found, z, P_55_40)) == pytest.approx(ln_qf, abs=1e-10)


def test_an_error_above_its_limit_fails_the_run(capsys):
    good = dict(case="outline", method="direct", max_rel_error=1e-14, reference=REF_BISECTION)
    assert check_accuracy([good])
    assert not check_accuracy([good, dict(good, max_rel_error=1e-6)])
    assert "accuracy FAILED: outline direct" in capsys.readouterr().out


def test_a_case_without_error_figures_plots_without_a_matplotlib_warning(tmp_path):
    import warnings

    from pipeline.bench.design import bench_design
    from pipeline.bench.main import plot_case

    rows = bench_design(quick=True)
    assert all(r.get("max_rel_error") is None for r in rows)  # nothing to plot against an error
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        path = plot_case("design", rows, tmp_path)
    assert path.stat().st_size > 0


def test_quick_leaves_the_pipeline_case_out():
    from pipeline.bench import DEFAULT_CASES, default_cases  # drawlab bench and python -m pipeline.bench

    assert "pipeline" in DEFAULT_CASES and "pipeline" not in default_cases(True)
    assert default_cases(False) == DEFAULT_CASES
