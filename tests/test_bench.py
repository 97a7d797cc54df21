"""drawlab bench runs and reports: rows with the documented fields, a plot (no timings asserted)."""

import json

from pipeline.bench import main


def test_quick_discharge_and_outline_cases_write_rows_and_plots(tmp_path):
    out = tmp_path / "bench"
    assert main(quick=True, json_path=tmp_path / "rows.json", out=out, cases=("discharge", "outline")) == 0
    rows = json.loads((tmp_path / "rows.json").read_text())
    fields = {"case", "method", "tolerance", "n_points", "seconds", "seconds_per_point", "max_rel_error"}
    assert rows and all(fields <= set(r) for r in rows)
    closed = [r for r in rows if r["case"] == "discharge" and r["method"] == "closed_form"]
    assert closed and closed[0]["n_points"] >= 100_000 and closed[0]["max_rel_error"] <= 1e-10
    assert {r["method"] for r in rows if r["case"] == "outline"} >= {"direct", "contour"}
    assert (out / "bench_discharge.png").stat().st_size > 0 and (out / "bench_outline.png").stat().st_size > 0
