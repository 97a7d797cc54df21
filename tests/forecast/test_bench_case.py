"""``drawlab bench --case forecast``: its rows name their references and meet the accuracy limits."""

from __future__ import annotations

import json

from pipeline.bench.forecast import REF_BRUTE, REF_CELLS
from pipeline.bench.main import main


def test_forecast_case_rows(tmp_path):
    assert main(quick=True, json_path=tmp_path / "rows.json", out=tmp_path, cases=("forecast",)) == 0
    rows = {r["method"]: r for r in json.loads((tmp_path / "rows.json").read_text())}
    assert set(rows) == {"fitted curve", "sampled curves' quadrature", "dilution entry"}
    assert rows["fitted curve"]["reference"] == rows["sampled curves' quadrature"]["reference"] == REF_CELLS
    assert rows["dilution entry"]["reference"] == REF_BRUTE
    assert rows["fitted curve"]["n_points"] == 400 and rows["fitted curve"]["samples"] == 200
    assert all(0.0 <= r["max_rel_error"] <= 0.005 for r in rows.values())
    assert (tmp_path / "bench_forecast.png").stat().st_size > 0
